"""The copilot file: JSON configuration and safetensors weights in a zip; nothing unpickled, nothing imported."""

import json
import pathlib
import pickle
import zipfile

import numpy as np
import pytest
import torch as th

import sb3_hrlpc.shared_control.policy as policy_module
from sb3_hrlpc import HRLPC, MaskableQRDQN, SharedControlPolicy
from sb3_hrlpc.constraints import PilotConstraint, Unconstrained
from sb3_hrlpc.constraints.demonstration import DemonstrationConstraint
from sb3_hrlpc.demonstrations import record_flights
from sb3_hrlpc.envs import LunarLanderTarget
from sb3_hrlpc.pilots import HeuristicPilot, NoisyPilot, pilot_population
from sb3_hrlpc.shared_control import OutcomeTrust, copilot_file
from sb3_hrlpc.shared_control.config import CopilotConfig
from sb3_hrlpc.shared_control.copilot_file import CopilotFileError, is_copilot_file, read_copilot
from sb3_hrlpc.shared_control.intent import (
    BayesianIntentDecoder,
    LSTMIntentDecoder,
    PriorMeanDecoder,
    default_intent_decoder,
)


def shared_observations(n: int = 64, seed: int = 0) -> np.ndarray:
    """``s*`` observations: 8 state values and a one-hot of the human's action."""
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1, 1, size=(n, 12)).astype(np.float32)
    obs[:, 6:8] = rng.uniform(size=(n, 2)) > 0.7
    obs[:, 8:] = np.eye(4, dtype=np.float32)[rng.integers(0, 4, n)]
    return obs


def episode_observations(n_steps: int = 40) -> np.ndarray:
    """One episode's ``s*`` (the decoders keep a history, so the actions are compared along an episode)."""
    (flight,) = record_flights(HeuristicPilot(), 1, seed=5, max_steps=n_steps)
    one_hot = np.eye(4, dtype=np.float32)[flight.actions]
    return np.concatenate([flight.observations[:, :8], one_hot], axis=1)


@pytest.fixture(scope="module")
def hrlpc_model():
    pilots = pilot_population()[:2]
    constraints = [Unconstrained(4), PilotConstraint(pilots[:1]), PilotConstraint(pilots)]
    return HRLPC("MlpPolicy", LunarLanderTarget(), constraints=constraints, policy_kwargs={"net_arch": [32, 32]})


def assert_same_actions_along_an_episode(original, loaded):
    obs = episode_observations()
    state_a = state_b = None
    for t in range(len(obs)):
        start = np.array([t == 0])
        a, state_a = original.predict(obs[t : t + 1], state=state_a, episode_start=start)
        b, state_b = loaded.predict(obs[t : t + 1], state=state_b, episode_start=start)
        assert a.tolist() == b.tolist(), f"step {t}"


def test_loaded_copilot_acts_like_the_original_with_the_bayesian_decoder(tmp_path, hrlpc_model):
    copilot = SharedControlPolicy(hrlpc_model, alpha=0.6, beta=0.3, intent=default_intent_decoder(), member=2)
    path = copilot.save(tmp_path / "copilot.zip")
    loaded = SharedControlPolicy.load(path)
    assert (loaded.alpha, loaded.beta, loaded.rule, loaded.member) == (0.6, 0.3, "hrlpc", copilot.member)
    obs9 = shared_observations()[:, :9]
    np.testing.assert_allclose(loaded.model.q_values(obs9), hrlpc_model.q_values(obs9, member=2), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(loaded.constraint.mask(obs9), copilot.constraint.mask(obs9))
    assert [m.name for m in loaded.intent.pilot_models] == [m.name for m in copilot.intent.pilot_models]
    assert_same_actions_along_an_episode(copilot, loaded)
    np.testing.assert_array_equal(copilot.predict(shared_observations())[0], loaded.predict(shared_observations())[0])
    again = SharedControlPolicy.load(loaded.save(tmp_path / "again.zip"))  # a loaded copilot saves again
    assert_same_actions_along_an_episode(copilot, again)


def test_the_file_holds_one_member_and_no_pickle(tmp_path, hrlpc_model):
    path = SharedControlPolicy(hrlpc_model, 0.5, 0.5, intent=PriorMeanDecoder(), member=1).save(tmp_path / "c.zip")
    with zipfile.ZipFile(path) as archive:
        assert sorted(archive.namelist()) == ["copilot.json", "weights.safetensors"]
        config = json.loads(archive.read("copilot.json"))
    assert config["format"] == "sb3_hrlpc.copilot" and config["format_version"] == 1
    assert config["member"] == hrlpc_model.members[1].name and config["constraint"]["type"]
    assert config["network"]["sizes"] == [9, 32, 32] and config["action_space"] == {"n": 4}
    _, tensors = read_copilot(path)
    assert tensors["q.hidden.0.weight"].shape == (9, 32)  # one member's slice, not the ensemble of 3
    whole_model = tmp_path / "model.zip"
    hrlpc_model.save(whole_model)
    assert path.stat().st_size < whole_model.stat().st_size / 2
    assert is_copilot_file(path) and not is_copilot_file(whole_model)


def test_qrdqn_copilot_with_a_learned_decoder_and_a_demonstration_constraint_round_trips(tmp_path):
    flights = record_flights(HeuristicPilot("expert"), 2, seed=0, max_steps=80)
    demo = DemonstrationConstraint.from_flights(flights, top_k=2, gradient_steps=100)
    model = MaskableQRDQN("MlpPolicy", LunarLanderTarget(), constraint=demo, policy_kwargs={"net_arch": [16]})
    decoder = LSTMIntentDecoder(hidden_size=8)
    copilot = SharedControlPolicy(model, alpha=0.4, beta=0.2, intent=decoder, rule="reddy")
    loaded = SharedControlPolicy.load(copilot.save(tmp_path / "qrdqn.zip"))
    assert isinstance(loaded.constraint, DemonstrationConstraint) and loaded.rule == "reddy"
    assert loaded.constraint.classifier_id == demo.classifier_id
    for key, value in decoder.network.state_dict().items():
        th.testing.assert_close(loaded.intent.network.state_dict()[key], value)
    assert_same_actions_along_an_episode(copilot, loaded)


def test_overrides_replace_saved_values(tmp_path, hrlpc_model):
    path = SharedControlPolicy(hrlpc_model, 0.6, 0.3, intent=PriorMeanDecoder()).save(tmp_path / "c.zip")
    loaded = SharedControlPolicy.load(path, alpha=0.9, intent=PriorMeanDecoder(target_range=(-0.2, 0.2)))
    assert loaded.alpha == 0.9 and loaded.beta == 0.3 and loaded.intent.target_range == (-0.2, 0.2)
    with pytest.raises(ValueError, match="alpha"):
        SharedControlPolicy.load(path, alpha=2.0)


def test_q_range_floor_is_saved_and_can_be_overridden(tmp_path, hrlpc_model):
    copilot = SharedControlPolicy(hrlpc_model, 0.6, 0.6, intent=PriorMeanDecoder(), min_q_range=5.0)
    path = copilot.save(tmp_path / "c.zip")
    assert SharedControlPolicy.load(path).min_q_range == 5.0
    assert SharedControlPolicy.load(path, min_q_range=0.0).min_q_range == 0.0
    with pytest.raises(ValueError, match="min_q_range"):
        SharedControlPolicy(hrlpc_model, 0.6, 0.6, intent=PriorMeanDecoder(), min_q_range=-1.0)


def test_override_action_and_cost_budget_are_saved_and_older_files_get_the_paper_defaults(tmp_path, hrlpc_model):
    copilot = SharedControlPolicy(
        hrlpc_model, 0.6, 0.6, intent=PriorMeanDecoder(), min_q_range=5.0, override_action="member", cost_memory=0.8
    )
    path = copilot.save(tmp_path / "c.zip")
    loaded = SharedControlPolicy.load(path)
    assert (loaded.override_action, loaded.cost_memory) == ("member", 0.8)
    assert SharedControlPolicy.load(path, cost_memory=None).budget is None
    older = SharedControlPolicy(hrlpc_model, 0.6, 0.6, intent=PriorMeanDecoder(), min_q_range=5.0)
    config, tensors = copilot_file.read_copilot(older.save(tmp_path / "old.zip"))
    del config["override_action"], config["cost_memory"]  # what files written before these options hold
    copilot_file.write_copilot(tmp_path / "old.zip", config, tensors)
    old = SharedControlPolicy.load(tmp_path / "old.zip")
    assert (old.override_action, old.cost_memory, old.min_q_range) == ("best", None, 5.0)


class MarkerPayload:
    """Unpickling this object creates the marker file: proof that code ran."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_a_pickle_payload_is_refused_and_runs_nothing(tmp_path):
    marker = tmp_path / "pwned"
    evil = tmp_path / "copilot.pkl"
    evil.write_bytes(pickle.dumps({"format": "sb3_hrlpc.SharedControlPolicy/1", "x": MarkerPayload(marker)}))
    with pytest.raises(CopilotFileError, match="pickle.*refuses"):
        SharedControlPolicy.load(evil)
    assert not marker.exists()
    # a zip with the right names whose weights are a pickle: safetensors refuses it, nothing is unpickled
    evil_zip = tmp_path / "evil.zip"
    with zipfile.ZipFile(evil_zip, "w") as archive:
        archive.writestr("copilot.json", json.dumps({"format": "sb3_hrlpc.copilot", "format_version": 1}))
        archive.writestr("weights.safetensors", pickle.dumps(MarkerPayload(marker)))
    with pytest.raises(CopilotFileError, match="damaged copilot file"):
        SharedControlPolicy.load(evil_zip)
    assert not marker.exists()


def test_corrupt_missing_and_foreign_files_give_clear_errors(tmp_path, hrlpc_model):
    path = SharedControlPolicy(hrlpc_model, 0.5, 0.5, intent=PriorMeanDecoder()).save(tmp_path / "c.zip")
    with pytest.raises(FileNotFoundError, match="No copilot file"):
        SharedControlPolicy.load(tmp_path / "missing.zip")
    with pytest.raises(CopilotFileError, match="is a directory"):
        SharedControlPolicy.load(tmp_path)
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(path.read_bytes()[:300])
    with pytest.raises(CopilotFileError, match="not a copilot file|damaged"):
        SharedControlPolicy.load(truncated)
    model_zip = tmp_path / "model.zip"
    hrlpc_model.save(model_zip)
    with pytest.raises(CopilotFileError, match="HRLPC.load"):
        SharedControlPolicy.load(model_zip)
    with zipfile.ZipFile(path) as archive:
        config, weights = json.loads(archive.read("copilot.json")), archive.read("weights.safetensors")
    for change, message in (
        ({"format_version": 99}, "newer"),
        ({"network": {**config["network"], "sizes": [9, 7]}}, "does not match its weights"),
        (
            {"decoder": {**config["decoder"], "class": "os.system"}},
            "its intent decoder is a os.system, a class this process has not defined",
        ),
        ({"alpha": None}, "damaged copilot file"),
    ):
        broken = tmp_path / "broken.zip"
        with zipfile.ZipFile(broken, "w") as archive:
            archive.writestr("copilot.json", json.dumps({**config, **change}))
            archive.writestr("weights.safetensors", weights)
        with pytest.raises(ValueError, match=message):
            SharedControlPolicy.load(broken)


def test_pretrained_loads_the_shipped_file_and_says_so_when_it_is_absent(tmp_path, hrlpc_model, monkeypatch):
    monkeypatch.setattr(policy_module, "pretrained_copilot_path", lambda: None)
    with pytest.raises(FileNotFoundError, match="ships no pretrained copilot"):
        SharedControlPolicy.pretrained()
    shipped = SharedControlPolicy(hrlpc_model, 0.6, 0.3, intent=PriorMeanDecoder()).save(tmp_path / "copilot.zip")
    monkeypatch.setattr(policy_module, "pretrained_copilot_path", lambda: shipped)
    copilot = SharedControlPolicy.pretrained(beta=0.1)
    assert (copilot.alpha, copilot.beta) == (0.6, 0.1)


def test_the_shipped_copilot_is_found_inside_the_package_when_present():
    path = policy_module.pretrained_copilot_path()
    assert path is None or (path.name == "copilot.zip" and is_copilot_file(path))


def test_the_shipped_copilot_has_the_settings_the_demo_and_docs_name():
    assert policy_module.pretrained_copilot_path() is not None  # this checkout ships sb3_hrlpc/data/copilot.zip
    copilot = SharedControlPolicy.pretrained()
    config = CopilotConfig.from_file()  # the file is the one record of the settings: the demo reads them from it
    assert (copilot.min_q_range, copilot.cost_memory) == (config.min_q_range, config.cost_memory) == (8.0, 0.5)
    assert (copilot.alpha, copilot.beta, copilot.override_action) == (0.6, 0.6, "best")
    # no trust (sb3_hrlpc/data/README.md, step 6: the earlier trust overrode a skilled pilot for good after one
    # miss); its decoder remembers which kind of pilot flies
    assert copilot.trust is None and config.trust_settings() is None
    assert copilot.intent.remember_pilots is True and copilot.learns_from_outcomes


def test_a_copilot_config_builds_the_copilot_it_reads_and_refuses_bad_settings(tmp_path, hrlpc_model):
    trust = OutcomeTrust(beta=0.9, patience=3)
    config = CopilotConfig(alpha=0.5, beta=0.4, min_q_range=2.0, cost_memory=0.5, trust=trust, decoder="prior")
    copilot = config.build(hrlpc_model)
    assert (copilot.alpha, copilot.beta, copilot.min_q_range, copilot.cost_memory) == (0.5, 0.4, 2.0, 0.5)
    assert isinstance(copilot.intent, PriorMeanDecoder) and copilot.trust is not trust
    assert copilot.trust.to_dict() == trust.to_dict()
    read = CopilotConfig.from_file(copilot.save(tmp_path / "c.zip"))
    assert (read.alpha, read.beta, read.min_q_range, read.cost_memory) == (0.5, 0.4, 2.0, 0.5)
    assert read.trust_settings() == trust.to_dict() and read.member == copilot.member
    assert_same_actions_along_an_episode(copilot, read.build(SharedControlPolicy.load(tmp_path / "c.zip").model))
    for bad, message in [
        ({"alpha": 1.5}, "alpha"),
        ({"beta": -0.1}, "beta"),
        ({"rule": "nobody"}, "Unknown arbitration rule"),
        ({"min_q_range": -1.0}, "min_q_range"),
        ({"override_action": "nobody"}, "override_action"),
        ({"cost_memory": 1.0}, "cost_memory"),
        ({"rule": "reddy", "trust": OutcomeTrust()}, "trust needs the 'hrlpc' rule"),
        ({"arbitration_actions": "some"}, "arbitration_actions"),
    ]:
        with pytest.raises(ValueError, match=message):
            CopilotConfig(**bad)
    with pytest.raises(TypeError, match="OutcomeTrust"):
        CopilotConfig(trust={"beta": 0.9})


def test_decoder_pilot_models_are_saved_by_name_or_parameters_and_unknown_ones_refused(tmp_path, hrlpc_model):
    custom = HeuristicPilot("my_expert", sink_gain=0.5)
    decoder = BayesianIntentDecoder([pilot_population()[3], custom], n_candidates=11)
    copilot = SharedControlPolicy(hrlpc_model, 0.5, 0.5, intent=decoder)
    loaded = SharedControlPolicy.load(copilot.save(tmp_path / "c.zip"))
    assert [m.name for m in loaded.intent.pilot_models] == ["pilot_04_aims_left", "my_expert"]
    assert loaded.intent.pilot_models[1].gains == custom.gains and loaded.intent.n_candidates == 11
    assert_same_actions_along_an_episode(copilot, loaded)
    unknown = BayesianIntentDecoder([NoisyPilot(HeuristicPilot("mine"), 0.1)])
    with pytest.raises(CopilotFileError, match="cannot be saved by name"):
        SharedControlPolicy(hrlpc_model, 0.5, 0.5, intent=unknown).save(tmp_path / "unknown.zip")
    assert not (tmp_path / "unknown.zip").exists()


@pytest.mark.parametrize("over", ["constraint", "supported", "all"])
def test_the_actions_arbitrated_over_survive_the_file(tmp_path, hrlpc_model, over):
    copilot = SharedControlPolicy(
        hrlpc_model, 0.6, 0.3, intent=default_intent_decoder(), member=1, arbitration_actions=over
    )
    loaded = SharedControlPolicy.load(copilot.save(tmp_path / f"copilot_{over}.zip"))
    obs9 = shared_observations()[:, :9]
    assert loaded.arbitration_actions == over
    np.testing.assert_array_equal(loaded.arbitration_constraint.mask(obs9), copilot.arbitration_constraint.mask(obs9))
    assert_same_actions_along_an_episode(copilot, loaded)


def test_the_shipped_copilot_told_no_outcome_acts_as_the_copilot_before_it_learned_from_outcomes():
    shipped = SharedControlPolicy.pretrained()
    before = SharedControlPolicy.pretrained(
        trust=None, intent=default_intent_decoder()
    )  # the file before the trust was added
    for _ in range(2):  # two episodes, and no outcome told between them
        assert_same_actions_along_an_episode(shipped, before)
    assert shipped.trust is None  # told a failure, it never turns cautious; a copilot given a trust does:
    trusting = SharedControlPolicy.pretrained(trust=OutcomeTrust(beta=1.0), intent=default_intent_decoder())
    trusting.observe_outcome("crashed")  # told a failure, it flies this pilot cautiously: it overrides more
    obs, states, overridden = episode_observations(200), [None, None], [0, 0]
    for t in range(len(obs)):
        for i, copilot in enumerate((trusting, before)):
            action, states[i] = copilot.predict(obs[t : t + 1], state=states[i], episode_start=np.array([t == 0]))
            overridden[i] += int(action[0] != obs[t, 8:].argmax())
    assert overridden[0] > overridden[1]


def test_saving_to_a_folder_or_failing_midway_leaves_no_temporary_file(tmp_path, hrlpc_model, monkeypatch):
    copilot = SharedControlPolicy(hrlpc_model, alpha=0.5, beta=0.5, intent=PriorMeanDecoder())
    folder = tmp_path / "copilots"
    folder.mkdir()
    with pytest.raises(IsADirectoryError, match="is a folder; give the copilot file's path"):
        copilot.save(folder)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["copilots"]  # no copilots.partial
    assert list(folder.iterdir()) == []

    def a_folder_appears(source, target):  # the path becomes a folder while the file is written
        pathlib.Path(target).mkdir()
        raise IsADirectoryError(21, "Is a directory", str(target))

    monkeypatch.setattr(copilot_file.os, "replace", a_folder_appears)
    with pytest.raises(IsADirectoryError, match="is a folder"):
        copilot.save(tmp_path / "late.zip")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["copilots", "late.zip"]  # late.zip: the folder
    monkeypatch.undo()

    def disk_full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(copilot_file.zipfile.ZipFile, "writestr", disk_full)
    with pytest.raises(OSError, match="No space left"):
        copilot.save(tmp_path / "full.zip")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["copilots", "late.zip"]
