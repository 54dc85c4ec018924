"""The examples run end to end (tiny budgets) and print what their docstrings promise."""

import importlib.util
import pathlib

import pytest

from sb3_hrlpc import HRLPC, SharedControlPolicy
from sb3_hrlpc.envs import OUTCOMES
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
    out = tmp_path / "lstm.decoder.zip"
    example.main(["--episodes", "10", "--epochs", "1", "--max-steps", "40", "--hidden-size", "8", "--out", str(out)])
    assert "held-out mean |target error|" in capsys.readouterr().out
    decoder = IntentDecoder.load(out)
    assert isinstance(decoder, LSTMIntentDecoder)


@pytest.mark.slow
def test_fly_copilot_example_prints_each_episode_and_a_table_that_agrees(capsys):
    example = load_example("fly_copilot")
    pilot = "volunteer_11_late_noisy"
    example.main(["--pilot", pilot, "--episodes", "2", "--max-steps", "300", "--table"])
    printed = capsys.readouterr().out.splitlines()
    episodes = [line.split() for line in printed if line.startswith("episode ")]
    assert [fields[1] for fields in episodes] == ["0:", "1:"]
    assert all(fields[2] in OUTCOMES for fields in episodes)
    returns = [float(fields[4]) for fields in episodes]
    assert all(0.0 <= float(fields[6]) <= 1.0 for fields in episodes)  # fidelity
    shared = [line.split() for line in printed if line.split()[:2] == [pilot, "shared"]]
    assert len(shared) == 1
    # the Gymnasium loop flies the same seeded episodes as evaluate_shared_control's shared mode
    assert float(shared[0][2]) == pytest.approx(sum(fields[2] == "landed" for fields in episodes) / 2)
    assert float(shared[0][8]) == pytest.approx(sum(returns) / 2, abs=0.1)


@pytest.mark.slow
def test_tune_alpha_beta_example_keeps_the_study_in_sqlite_and_saves_a_loadable_copilot(tmp_path, capsys):
    example = load_example("tune_alpha_beta")
    storage, out = tmp_path / "tuning.db", tmp_path / "copilot_tuned.zip"
    args = ["--episodes", "1", "--volunteers", "2", "--max-steps", "400", "--storage", str(storage), "--out", str(out)]
    example.main(["--trials", "2", *args])
    assert "2 trials in study 'hrlpc_alpha_beta'" in capsys.readouterr().out
    assert storage.is_file()
    example.main(["--trials", "1", "--sampler-seed", "7", *args])  # a second worker joins the same study
    printed = capsys.readouterr().out
    assert "3 trials in study 'hrlpc_alpha_beta'" in printed
    tuned = SharedControlPolicy.load(out)
    assert f"tuned copilot (alpha {tuned.alpha:.3f}, beta {tuned.beta:.3f}) saved to {out}" in printed


@pytest.mark.slow
def test_tensorboard_example_writes_sb3_and_hrlpc_scalars(tmp_path, capsys):
    example = load_example("tensorboard_training")
    logdir = tmp_path / "runs"
    example.main(["--timesteps", "1500", "--learning-starts", "500", "--pilots", "2", "--logdir", str(logdir)])
    printed = capsys.readouterr().out
    assert f"tensorboard --logdir {logdir}" in printed
    run_dir = logdir / "HRLPC_1"
    assert list(run_dir.glob("events.out.tfevents.*"))
    scalars = example.read_scalars(run_dir)
    for tag in ("rollout/ep_rew_mean", "train/loss", "hrlpc/episodes", "hrlpc/successes", "hrlpc/active_members"):
        assert scalars[tag] > 0
        assert tag in printed
    for member in ("unconstrained", "safe", "all_pilots", "pilot_01_expert~0.25"):
        for name in ("mean_return", "ucb", "episodes", "active"):
            assert scalars[f"members/{member}/{name}"] > 0
