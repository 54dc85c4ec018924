"""Intent decoder files: JSON and safetensors in a zip; nothing unpickled, nothing imported, old pickles read safely."""

from __future__ import annotations

import io
import json
import pathlib
import pickle
import warnings
import zipfile

import numpy as np
import pytest
import torch as th
from test_intent_adaptive import land  # tests/test_intent_adaptive.py
from test_intent_calibrated import BangBangPilot  # tests/test_intent_calibrated.py

from sb3_hrlpc.cli import main
from sb3_hrlpc.shared_control.config import decoder_from_spec
from sb3_hrlpc.shared_control.decoder_file import DecoderFileError
from sb3_hrlpc.shared_control.intent import (
    AdaptiveIntentDecoder,
    CalibratedIntentDecoder,
    IntentDecoder,
    LSTMIntentDecoder,
    PriorMeanDecoder,
    collect_pilot_rollouts,
    default_intent_decoder,
    gain_tolerant_intent_decoder,
)


@pytest.fixture(scope="module")
def flights():
    return collect_pilot_rollouts([BangBangPilot()], n_episodes=4, seed=0, max_steps=80)


def learned_from_landings(flights) -> CalibratedIntentDecoder:
    """What ``hrlpc play --decoder adaptive --save-decoder FILE`` writes: the model learned from the landings."""
    adaptive = AdaptiveIntentDecoder(min_landings=2, epochs=2, lags=(3,), population_weight=0.3)
    land(adaptive, flights, range(2))
    return adaptive.calibrated_decoder(0)


# every kind of decoder the CLI writes (train-decoder, calibrate, play --save-decoder), and the Bayesian ones
KINDS = {
    "lstm": lambda flights: LSTMIntentDecoder(hidden_size=16),
    "calibrated": lambda flights: CalibratedIntentDecoder.fit(flights, epochs=2, lags=(2,), population_weight=0.5)[0],
    "learned-from-landings": learned_from_landings,
    "adaptive": lambda flights: AdaptiveIntentDecoder(min_landings=4, lags=(3,)),
    "bayes": lambda flights: default_intent_decoder(),
    "gain-tolerant": lambda flights: gain_tolerant_intent_decoder(),
    "prior": lambda flights: PriorMeanDecoder(),
}


class MarkerPayload:
    """Unpickling this object creates the marker file: proof that code ran."""

    def __init__(self, marker: pathlib.Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def write_decoder_zip(path: pathlib.Path, decoder: dict, weights: bytes | None = None) -> pathlib.Path:
    """A decoder file written by hand: ``decoder.json`` with ``decoder`` and the given (or empty) weights."""
    from safetensors.torch import save

    with zipfile.ZipFile(path, "w") as archive:
        config = {"format": "sb3_hrlpc.intent_decoder", "format_version": 1, "decoder": decoder}
        archive.writestr("decoder.json", json.dumps(config))
        archive.writestr("weights.safetensors", save({}) if weights is None else weights)
    return path


@pytest.mark.parametrize("kind", KINDS)
def test_every_kind_of_saved_decoder_round_trips_with_identical_estimates(flights, tmp_path, kind):
    decoder = KINDS[kind](flights)
    expected = decoder.decode_episodes(flights.observations, flights.lengths)
    path = tmp_path / "me.decoder.zip"
    decoder.save(path)
    buffer = io.BytesIO()
    decoder.save(buffer)
    buffer.seek(0)
    for loaded in (IntentDecoder.load(path), type(decoder).load(buffer), decoder_from_spec(path)):
        assert type(loaded) is type(decoder) and repr(loaded) == repr(decoder)
        np.testing.assert_array_equal(loaded.decode_episodes(flights.observations, flights.lengths), expected)
    with zipfile.ZipFile(path) as archive:  # JSON and safetensors, no pickle inside
        assert sorted(archive.namelist()) == ["decoder.json", "weights.safetensors"]
        assert json.loads(archive.read("decoder.json"))["decoder"]["class"] == type(decoder).__name__
    assert not path.with_name(path.name + ".partial").exists()


def test_the_path_is_kept_as_given_whatever_its_suffix(tmp_path, flights):
    path = tmp_path / "old_name.pt"
    LSTMIntentDecoder(hidden_size=8).save(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old_name.pt"]
    assert isinstance(IntentDecoder.load(path), LSTMIntentDecoder)


def test_an_old_torch_pickled_decoder_is_read_with_the_safe_loader_and_a_warning_to_save_it_again(flights, tmp_path):
    decoder = CalibratedIntentDecoder.fit(flights, epochs=2)[0]
    old = tmp_path / "calibrated.pt"
    th.save(decoder.to_dict(), old)  # what IntentDecoder.save wrote before the safe format
    with pytest.warns(FutureWarning, match=r"old format .* save it again in the safe format"):
        loaded = IntentDecoder.load(old)
    np.testing.assert_array_equal(
        loaded.decode_episodes(flights.observations, flights.lengths),
        decoder.decode_episodes(flights.observations, flights.lengths),
    )


def test_an_old_pickled_decoder_holding_python_objects_is_refused_in_one_line(tmp_path):
    old = tmp_path / "bayes.pt"
    th.save(default_intent_decoder().to_dict(), old)  # its pilot models are pickled objects
    with pytest.raises(DecoderFileError, match="refuses it") as refused:
        IntentDecoder.load(old)
    assert "\n" not in str(refused.value) and "decoder.save(" in str(refused.value)


@pytest.mark.parametrize("writer", ["pickle", "torch.save"])
def test_a_crafted_pickle_is_refused_and_runs_nothing(tmp_path, capsys, writer):
    marker = tmp_path / "pwned"
    crafted = tmp_path / "crafted.pt"
    payload = {"class": "PriorMeanDecoder", "config": {"n_actions": MarkerPayload(marker)}}
    if writer == "pickle":
        crafted.write_bytes(pickle.dumps(payload))
    else:
        th.save(payload, crafted)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing is read, so no old-format warning either
        with pytest.raises(DecoderFileError, match="refuses it"):
            IntentDecoder.load(crafted)
        with pytest.raises(
            ValueError, match="^decoder .*crafted.pt' is not a saved intent decoder: it is a pickle .* refuses it"
        ):
            decoder_from_spec(crafted)
    assert main(["evaluate", "--decoder", str(crafted), "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"hrlpc evaluate: --decoder '{crafted}' is not a saved intent decoder: it is a pickle")
    assert len(err.splitlines()) == 1
    assert "refuses it" in err
    assert not marker.exists()


def test_a_decoder_file_whose_weights_are_a_pickle_is_damaged_and_runs_nothing(tmp_path):
    marker = tmp_path / "pwned"
    crafted = write_decoder_zip(
        tmp_path / "crafted.decoder.zip",
        {"class": "PriorMeanDecoder", "format_version": 1, "config": {}, "weights": {}},
        weights=pickle.dumps(MarkerPayload(marker)),
    )
    with pytest.raises(DecoderFileError, match="damaged intent decoder file"):
        IntentDecoder.load(crafted)
    assert not marker.exists()


@pytest.mark.parametrize(
    "name, message",
    [
        ("NoSuchDecoder", r"Unknown intent decoder class 'NoSuchDecoder'; known: \[.*'LSTMIntentDecoder'"),
        ("os:system", "Unknown intent decoder class 'os:system'.*imports nothing a saved decoder names"),
        ("sb3_hrlpc.shared_control.intent.lstm.LSTMIntentDecoder", "never a module: sb3_hrlpc imports nothing"),
        (["PriorMeanDecoder"], "names no decoder class"),
    ],
)
def test_a_decoder_file_naming_an_unknown_class_or_an_import_path_is_refused(tmp_path, name, message):
    path = write_decoder_zip(tmp_path / "x.decoder.zip", {"class": name, "format_version": 1, "config": {}})
    with pytest.raises(DecoderFileError, match=message):
        IntentDecoder.load(path)
    with pytest.raises(ValueError, match=message):
        decoder_from_spec(path)


def test_damaged_foreign_and_newer_files_give_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="No intent decoder file"):
        IntentDecoder.load(tmp_path / "missing.decoder.zip")
    with pytest.raises(DecoderFileError, match="is a directory"):
        IntentDecoder.load(tmp_path)
    text = tmp_path / "notes.txt"
    text.write_text("not a decoder")
    with pytest.raises(DecoderFileError, match="not a zip archive"):
        IntentDecoder.load(text)
    good = tmp_path / "prior.decoder.zip"
    PriorMeanDecoder().save(good)
    truncated = tmp_path / "truncated.decoder.zip"
    truncated.write_bytes(good.read_bytes()[:100])
    with pytest.raises(DecoderFileError, match="not a zip archive|damaged"):
        IntentDecoder.load(truncated)
    copilot = tmp_path / "copilot.zip"
    with zipfile.ZipFile(copilot, "w") as archive:
        archive.writestr("copilot.json", "{}")
    with pytest.raises(DecoderFileError, match="it is a copilot file: load it with SharedControlPolicy.load"):
        IntentDecoder.load(copilot)
    with zipfile.ZipFile(good) as archive:
        config, weights = json.loads(archive.read("decoder.json")), archive.read("weights.safetensors")
    newer = tmp_path / "newer.decoder.zip"
    with zipfile.ZipFile(newer, "w") as archive:
        archive.writestr("decoder.json", json.dumps({**config, "format_version": 99}))
        archive.writestr("weights.safetensors", weights)
    with pytest.raises(DecoderFileError, match="newer than this sb3_hrlpc reads"):
        IntentDecoder.load(newer)


def test_a_decoder_file_given_as_a_model_says_what_it_is(tmp_path):
    from sb3_hrlpc import HRLPC

    path = tmp_path / "me.decoder.zip"
    PriorMeanDecoder().save(path)
    with pytest.raises(ValueError, match="is an intent decoder file .* --decoder FILE"):
        HRLPC.load(path)


def test_the_package_never_unpickles_with_weights_only_false():
    package = pathlib.Path(__file__).resolve().parents[1] / "sb3_hrlpc"
    offenders = [
        str(path)
        for path in package.rglob("*.py")
        if "weights_only=False" in path.read_text(encoding="utf-8").replace(" ", "")
    ]
    assert offenders == []
