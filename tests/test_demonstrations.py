"""Recorded flights and the constraint learned from them (sb3_hrlpc.demonstrations, DemonstrationConstraint)."""

import json

import numpy as np
import pytest
import torch as th

from sb3_hrlpc.cli import main
from sb3_hrlpc.constraints import Unconstrained
from sb3_hrlpc.constraints.base import EmptyMaskError
from sb3_hrlpc.constraints.demonstration import DemonstrationConstraint, demonstration_constraints
from sb3_hrlpc.demonstrations import (
    FLIGHT_FORMAT,
    Flight,
    FlightRecorder,
    append_flights,
    flight_arrays,
    read_flights,
    record_flights,
)
from sb3_hrlpc.pilots import HeuristicPilot, NoisyPilot

FAST = {"gradient_steps": 300}


@pytest.fixture(scope="module", autouse=True)
def one_thread_for_module_fixtures():
    """Module fixtures are set up before the per-test one-thread fixture: fit them on one thread too."""
    previous = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(previous)


@pytest.fixture(scope="module")
def expert_flights():
    return record_flights(HeuristicPilot("expert"), 12, seed=0)


@pytest.fixture(scope="module")
def held_out_states():
    observations, _ = flight_arrays(record_flights(HeuristicPilot("expert"), 5, seed=1000))
    return observations


@pytest.fixture(scope="module")
def constraint(expert_flights):
    return DemonstrationConstraint.from_flights(expert_flights, top_k=1)


def test_recorded_flights_hold_what_the_pilot_saw_and_did_and_read_back_identically(tmp_path, expert_flights):
    path = tmp_path / "flights.jsonl"
    append_flights(path, expert_flights[:3])
    append_flights(path, expert_flights[3:4])  # appending adds lines, never rewrites
    lines = path.read_text().splitlines()
    assert len(lines) == 4
    first = json.loads(lines[0])
    assert first["format"] == FLIGHT_FORMAT and first["pilot"] == "expert" and first["seed"] == 0
    assert first["steps"] == len(first["observations"]) == len(first["actions"]) == len(first["applied"])
    assert all(len(row) == 9 for row in first["observations"])
    assert first["observations"][0][8] == pytest.approx(first["target_x"])  # the pilot sees the target
    back = read_flights(path)
    for original, loaded in zip(expert_flights[:4], back, strict=True):
        np.testing.assert_array_equal(original.observations, loaded.observations)
        np.testing.assert_array_equal(original.actions, loaded.actions)
        assert (loaded.outcome, loaded.seed, loaded.mode) == (original.outcome, original.seed, "solo")
    # the actions are the pilot's own: replaying them on its observations gives the same actions
    pilot = HeuristicPilot("expert")
    np.testing.assert_array_equal(pilot.intended_action(back[0].observations), back[0].actions)


def test_simulated_pilots_with_mistakes_are_recorded_in_the_same_format(tmp_path):
    path = tmp_path / "noisy.jsonl"
    flights = record_flights(NoisyPilot(HeuristicPilot(), 0.5, name="noisy"), 2, path=path, seed=3, max_steps=40)
    assert [f.steps for f in flights] == [40, 40] and {f.outcome for f in flights} == {"stopped"}
    back = read_flights(path)
    assert [f.pilot for f in back] == ["noisy", "noisy"] and [f.seed for f in back] == [3, 4]
    # a noisy pilot's actions differ from its intended ones somewhere
    assert np.any(back[0].actions != HeuristicPilot().intended_action(back[0].observations))


def test_zero_flights_write_nothing(tmp_path):
    path = tmp_path / "none.jsonl"
    assert record_flights(HeuristicPilot(), 0, path=path) == []
    assert not path.exists()


def test_bad_flight_files_give_errors_naming_the_file_and_line(tmp_path, expert_flights):
    with pytest.raises(FileNotFoundError, match="hrlpc play --record"):
        read_flights(tmp_path / "missing.jsonl")
    path = tmp_path / "broken.jsonl"
    append_flights(path, expert_flights[:1])
    with open(path, "a") as file:
        file.write('{"format": "something else"}\n')
    with pytest.raises(ValueError, match=r"broken.jsonl, line 2: not a recorded flight"):
        read_flights(path)
    with pytest.raises(ValueError, match="one observation, one pilot action"):
        Flight(np.zeros((3, 9)), np.zeros(2), np.zeros(3), 0.0, "crashed", 0.0, "p")
    with pytest.raises(ValueError, match="actions must lie in"):
        Flight(np.zeros((1, 9)), [7], [0], 0.0, "crashed", 0.0, "p")


def test_flights_are_never_appended_to_a_file_of_something_else(tmp_path, expert_flights, capsys):
    from sb3_hrlpc.cli import main

    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")
    with pytest.raises(ValueError, match="'.*notes.txt' is not a flight file"):
        append_flights(notes, expert_flights[:1])
    assert main(["play", "--solo", "--episodes", "1", "--record", str(notes)]) == 2  # refused before flying
    assert "--record: " in capsys.readouterr().err
    assert notes.read_text() == "my notes\n"  # untouched
    append_flights(tmp_path / "empty.jsonl", [])  # a new or empty file takes flights
    assert len(read_flights(append_flights(tmp_path / "empty.jsonl", expert_flights[:1]))) == 1


def test_recorder_keeps_the_pilot_and_the_applied_action_apart():
    recorder = FlightRecorder("person", seed=5, mode="shared")
    recorder.step(np.arange(9), action=2, applied=1)
    recorder.step(np.arange(9), action=0)
    flight = recorder.finish("crashed", -100.0, target_x=0.25)
    assert flight.actions.tolist() == [2, 0] and flight.applied.tolist() == [1, 0]
    assert flight.mode == "shared" and flight.timestamp and flight.steps == 2


# ---------------------------------------------------------------------------- DemonstrationConstraint
def test_constraint_learned_from_expert_flights_agrees_with_the_expert_on_held_out_states(constraint, held_out_states):
    intended = HeuristicPilot().intended_action(held_out_states)
    probs = constraint.action_preferences(held_out_states)
    assert probs.shape == (len(held_out_states), 4)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, atol=1e-5)
    agreement = np.mean(probs.argmax(axis=1) == intended)
    most_common = np.bincount(intended, minlength=4).max() / len(intended)  # always guessing one action
    assert agreement > 0.65 and agreement > most_common + 0.15
    loose = constraint.with_allowance(top_k=2)
    allowed = loose.mask(held_out_states)[np.arange(len(intended)), intended]
    assert allowed.mean() > 0.85 and allowed.mean() > agreement


def test_masks_are_vectorised_and_never_empty(constraint, held_out_states):
    batch = held_out_states[:50]
    masks = constraint.mask(batch)
    assert masks.shape == (50, 4) and masks.sum(axis=1).tolist() == [1] * 50
    np.testing.assert_array_equal(constraint.mask(batch[7]), masks[7])
    strict = constraint.with_allowance(threshold=1.0)  # no action reaches p = 1: only the top-1 is left
    assert strict.mask(batch).sum(axis=1).min() == 1
    far = np.full((4, 9), 50.0, dtype=np.float32)  # states far from any flight still allow something
    assert constraint.mask(far).any(axis=1).all()


def test_hierarchy_orders_the_same_flights_by_allowance_and_unconstrained_is_looser(constraint, expert_flights):
    top1, top2, top3 = constraint, constraint.with_allowance(top_k=2), constraint.with_allowance(top_k=3)
    assert top2.is_looser_than(top1) and top3.is_looser_than(top2) and not top1.is_looser_than(top2)
    low, high = constraint.with_allowance(threshold=0.05), constraint.with_allowance(threshold=0.3)
    assert low.is_looser_than(high) and not high.is_looser_than(low)
    unconstrained = Unconstrained(4)
    assert unconstrained.is_looser_than(top3) and not top3.is_looser_than(unconstrained)
    other = DemonstrationConstraint.from_flights(expert_flights[:2], top_k=3, **FAST)  # another fit
    assert other.declared_looser_than(top1) is None  # not declared: compared on states
    with pytest.raises(ValueError, match="pass observations"):
        other.is_looser_than(top1)


def test_constraint_saves_as_json_and_loads_with_the_same_masks(tmp_path, constraint, held_out_states):
    path = constraint.with_allowance(threshold=0.2).save(tmp_path / "demo.json")
    config = json.loads(path.read_text())
    assert config["type"] == "DemonstrationConstraint" and config["threshold"] == 0.2
    loaded = DemonstrationConstraint.load(path)
    assert loaded.name == "demo(expert,p>=0.2)" and loaded.classifier_id == constraint.classifier_id
    np.testing.assert_array_equal(
        loaded.mask(held_out_states), constraint.with_allowance(threshold=0.2).mask(held_out_states)
    )
    assert loaded.declared_looser_than(constraint.with_allowance(threshold=0.5)) is True
    path.write_text("not json")
    with pytest.raises(ValueError, match="not a saved DemonstrationConstraint"):
        DemonstrationConstraint.load(path)
    with pytest.raises(ValueError, match="base64 safetensors"):
        DemonstrationConstraint.from_config({**config, "weights": "AAAA"})


def test_learns_from_flight_files_and_rejects_bad_settings(tmp_path, expert_flights):
    path = append_flights(tmp_path / "f.jsonl", expert_flights[:1])
    learned = DemonstrationConstraint.from_flights(path, **FAST)
    assert learned.top_k == 2 and learned.source == "expert"
    with pytest.raises(ValueError, match="exactly one of top_k"):
        learned.with_allowance(top_k=2, threshold=0.1)
    with pytest.raises(ValueError, match="top_k must be"):
        learned.with_allowance(top_k=5)
    with pytest.raises(ValueError, match="No recorded steps"):
        DemonstrationConstraint.from_flights([], **FAST)
    with pytest.raises(ValueError, match="expects observations"):
        learned.action_preferences(np.zeros((2, 12)))
    assert issubclass(EmptyMaskError, ValueError)


def test_hrlpc_train_with_constraints_from_flights_adds_the_persons_members(tmp_path, expert_flights, capsys):
    flights = append_flights(tmp_path / "me.jsonl", expert_flights[:2])
    out = tmp_path / "run"
    argv = ["train", "--timesteps", "200", "--learning-starts", "100", "--constraints", "unconstrained"]
    assert main([*argv, "--constraints-from", str(flights), "--verbose", "0", "--out", str(out)]) == 0
    table = capsys.readouterr().out
    assert "demo(expert,top1)" in table and "demo(expert,top2)" in table
    missing = [*argv, "--constraints-from", str(tmp_path / "missing.jsonl"), "--out", str(tmp_path / "other")]
    assert main(missing) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--constraints-from: No flight file" in err[0]


def test_demonstration_constraints_share_one_classifier_in_a_hierarchy(expert_flights):
    top1, top2, top4 = demonstration_constraints(expert_flights[:2], top_ks=(1, 2, 4))
    assert top1.classifier_id == top2.classifier_id == top4.classifier_id
    assert top4.is_looser_than(top2) and top2.is_looser_than(top1)
    with pytest.raises(ValueError, match="distinct"):
        demonstration_constraints(expert_flights[:1], top_ks=(2, 2))


def test_a_flight_file_that_starts_with_a_blank_line_still_takes_flights(tmp_path, expert_flights):
    path = tmp_path / "flights.jsonl"
    append_flights(path, expert_flights[:1])
    path.write_text("\n" + path.read_text())  # read_flights skips blank lines, so appending must accept it too
    append_flights(path, expert_flights[1:2])
    assert len(read_flights(path)) == 2


def test_a_flight_with_a_non_finite_target_or_state_is_refused_naming_the_file_line_and_episode(
    tmp_path, expert_flights
):
    with pytest.raises(ValueError, match="target_x must be a finite number, got nan"):
        Flight(np.zeros((2, 9)), np.zeros(2), np.zeros(2), float("nan"), "crashed", 0.0, "p")
    states = np.zeros((3, 9))
    states[1, 4] = np.inf
    with pytest.raises(ValueError, match="observations must be finite numbers, .* at step 1"):
        Flight(states, np.zeros(3), np.zeros(3), 0.0, "crashed", 0.0, "p")
    path = tmp_path / "nan_target.jsonl"
    append_flights(path, expert_flights[:2])
    lines = path.read_text().splitlines()
    lines[1] = lines[1].replace(f'"target_x":{expert_flights[1].target_x!r}', '"target_x":NaN')
    assert "NaN" in lines[1]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"nan_target.jsonl, line 2: not a recorded flight \(episode 2 of the file"):
        read_flights(path)
