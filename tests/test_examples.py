"""The examples run end to end (tiny budgets) and print what their docstrings promise."""

import importlib.util
import pathlib

import pytest

from sb3_hrlpc import HRLPC
from sb3_hrlpc.shared_control.intent import IntentDecoder, LSTMIntentDecoder

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"


def load_example(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_train_hrlpc_example_prints_the_member_table_and_saves_a_loadable_model(tmp_path, capsys):
    example = load_example("train_hrlpc")
    out = tmp_path / "hrlpc_lander"
    example.main(["--quick", "--timesteps", "1200", "--learning-starts", "600", "--verbose", "0", "--out", str(out)])
    printed = capsys.readouterr().out
    model = HRLPC.load(out)
    assert model.num_timesteps >= 1200 and model.n_members == 9
    for member in model.members:  # the table names every member
        assert member.name in printed
    assert f"best member: {model.best_member().name}" in printed
    assert f"saved to {out}.zip" in printed


def test_train_intent_decoder_example_saves_a_decoder_that_loads(tmp_path, capsys):
    example = load_example("train_intent_decoder")
    out = tmp_path / "lstm.pt"
    example.main(["--episodes", "10", "--epochs", "1", "--max-steps", "40", "--hidden-size", "8", "--out", str(out)])
    assert "held-out mean |target error|" in capsys.readouterr().out
    decoder = IntentDecoder.load(out)
    assert isinstance(decoder, LSTMIntentDecoder)
