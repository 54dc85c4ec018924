"""Tests of the simulated and keyboard pilots (sb3_hrlpc.pilots)."""

from __future__ import annotations

import ast
import csv
import pickle
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import sb3_hrlpc  # noqa: F401  (registers the env)
import sb3_hrlpc.pilots
from sb3_hrlpc.pilots import (
    BiasedPilot,
    FatiguePilot,
    HeuristicPilot,
    KeyboardPilot,
    LaggyPilot,
    NoisyPilot,
    Pilot,
    SensorPilot,
    flawed_pilot_population,
    make_pilot,
    pilot_population,
    run_episode,
    volunteer_population,
)
from sb3_hrlpc.pilots.base import (
    FIRE_LEFT,
    FIRE_MAIN,
    FIRE_RIGHT,
    NOOP,
    KnowledgePilot,
    PreferencePilot,
    break_ties_toward,
    spawn_seeds,
)
from sb3_hrlpc.pilots.heuristic import heuristic_commands
from sb3_hrlpc.pilots.mistakes import SWAP_SIDES
from sb3_hrlpc.pilots.populations import ALL_SPECS

RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "pilots.csv"
FLAWED_RESULTS = RESULTS.with_name("pilots_flawed.csv")


@pytest.fixture(scope="module")
def env():
    env = gym.make("sb3_hrlpc/LunarLanderTarget-v0")
    yield env
    env.close()


def random_observations(n: int, seed: int = 0) -> np.ndarray:
    """Plausible LunarLanderTarget observations (airborne mostly, some with a leg down)."""
    rng = np.random.default_rng(seed)
    obs = np.column_stack(
        [
            rng.uniform(-1, 1, n),
            rng.uniform(0, 1.5, n),
            rng.uniform(-0.6, 0.6, n),
            rng.uniform(-0.8, 0.3, n),
            rng.uniform(-0.5, 0.5, n),
            rng.uniform(-0.5, 0.5, n),
            rng.random(n) < 0.1,
            rng.random(n) < 0.1,
            rng.uniform(-0.5, 0.5, n),
        ]
    )
    return obs.astype(np.float32)


class CyclingPilot:
    """A stub pilot that never repeats itself: action t % 4 at step t."""

    name = "cycling"

    def __init__(self) -> None:
        self.t = 0

    def reset(self, seed: int | None = None) -> None:
        self.t = 0

    def act(self, obs: np.ndarray) -> int:
        self.t += 1
        return (self.t - 1) % 4


def actions_on(pilot, observations: np.ndarray, seed: int = 0) -> np.ndarray:
    pilot.reset(seed=seed)
    return np.array([pilot.act(o) for o in observations])


# ---------------------------------------------------------------------------------------------- the env's actions
def test_left_engine_pushes_lander_left_and_right_engine_right(env):
    # KeyboardPilot maps LEFT to action 1 and RIGHT to action 3; this is the physics that justifies it.
    final = {}
    for action in (NOOP, FIRE_LEFT, FIRE_RIGHT):
        obs, _ = env.reset(seed=3, options={"target_x": 0.0})
        for _ in range(5):
            obs, *_ = env.step(action)
        final[action] = obs
    assert final[FIRE_LEFT][2] < final[NOOP][2] < final[FIRE_RIGHT][2]  # horizontal speed
    assert final[FIRE_LEFT][4] > final[NOOP][4] > final[FIRE_RIGHT][4]  # angle (counter-clockwise positive)


# ---------------------------------------------------------------------------------------------- protocol, shapes
def test_every_pilot_satisfies_the_protocol_and_wrappers_expose_knowledge_only_when_inner_has_it():
    expert = HeuristicPilot()
    wrappers = [
        NoisyPilot(expert, 0.1),
        LaggyPilot(expert, 0.5),
        FatiguePilot(expert),
        BiasedPilot(expert, 0.1),
        SensorPilot(),
    ]
    for pilot in [expert, *wrappers, KeyboardPilot(open_window=False)]:
        assert isinstance(pilot, Pilot)
    for pilot in [expert, *wrappers]:
        assert isinstance(pilot, KnowledgePilot)
    no_knowledge = NoisyPilot(CyclingPilot(), 0.1)
    assert isinstance(no_knowledge, Pilot)
    assert not isinstance(no_knowledge, KnowledgePilot)
    assert not hasattr(LaggyPilot(no_knowledge, 0.5), "intended_action")


@pytest.mark.parametrize("pilot", [HeuristicPilot(), SensorPilot(), *pilot_population()], ids=lambda p: p.name)
def test_intended_action_on_a_batch_equals_per_row_calls(pilot):
    obs = random_observations(64)
    batch = pilot.intended_action(obs)
    assert batch.shape == (64,)
    assert batch.dtype == np.int64
    rows = np.array([pilot.intended_action(o) for o in obs])
    np.testing.assert_array_equal(batch, rows)
    assert np.ndim(pilot.intended_action(obs[0])) == 0
    assert set(np.unique(batch)) <= {0, 1, 2, 3}


def test_intended_action_rejects_an_observation_without_the_target():
    with pytest.raises(ValueError, match=r"shape \(9,\)"):
        HeuristicPilot().intended_action(np.zeros(8))


def test_wrappers_reject_bad_parameters_and_non_pilots():
    with pytest.raises(ValueError, match="epsilon"):
        NoisyPilot(HeuristicPilot(), 1.5)
    with pytest.raises(ValueError, match="p_repeat"):
        LaggyPilot(HeuristicPilot(), -0.1)
    with pytest.raises(ValueError, match="mode"):
        FatiguePilot(HeuristicPilot(), mode="sleepy")
    with pytest.raises(ValueError, match="burst_length"):
        FatiguePilot(HeuristicPilot(), burst_length=(5, 2))
    with pytest.raises(TypeError, match="wraps a pilot"):
        NoisyPilot(object(), 0.1)


# ---------------------------------------------------------------------------------------------- the expert
def test_expert_lands_on_target_in_most_seeded_episodes(env):
    expert = HeuristicPilot()
    outcomes = [run_episode(expert, env, seed=100 + k).outcome for k in range(10)]
    assert outcomes.count("landed") >= 8, outcomes


def test_expert_lands_on_a_target_fixed_far_to_the_side(env):
    for target in (-0.6, 0.6):
        result = run_episode(HeuristicPilot(), env, seed=7, options={"target_x": target})
        assert result.outcome == "landed"


def test_detuned_expert_with_hard_landing_gains_crashes_more_than_the_expert(env):
    poor = [run_episode(HeuristicPilot(sink_gain=0.3), env, seed=200 + k).outcome for k in range(6)]
    good = [run_episode(HeuristicPilot(), env, seed=200 + k).outcome for k in range(6)]
    assert good.count("landed") - poor.count("landed") >= 4, (good, poor)


def test_sensor_pilot_steers_toward_the_target_and_never_fires_the_main_engine():
    obs = random_observations(500)
    actions = SensorPilot(deadband=0.1).intended_action(obs)
    assert not np.any(actions == FIRE_MAIN)
    to_target = obs[:, 8] - obs[:, 0]
    assert np.all(actions[to_target > 0.1] == FIRE_RIGHT)
    assert np.all(actions[to_target < -0.1] == FIRE_LEFT)
    assert np.all(actions[np.abs(to_target) < 0.1] == NOOP)


# ---------------------------------------------------------------------------------------------- mistake models
def test_noisy_pilot_changes_about_three_quarters_of_epsilon_of_the_actions():
    expert = HeuristicPilot()
    obs = random_observations(6000, seed=1)
    noisy = NoisyPilot(expert, epsilon=0.2)
    changed = np.mean(actions_on(noisy, obs, seed=5) != expert.intended_action(obs))
    assert changed == pytest.approx(0.2 * 3 / 4, abs=0.02)
    np.testing.assert_array_equal(noisy.intended_action(obs), expert.intended_action(obs))


class AvoidingPilot(CyclingPilot):
    """A stub pilot whose action always differs from its wrapper's previous one, so any repeat is the lag."""

    wrapper: LaggyPilot | None = None

    def act(self, obs: np.ndarray) -> int:
        last = self.wrapper.last_action
        return 0 if last is None else (last + 1) % 4


def test_laggy_pilot_repeats_its_previous_action_with_probability_p():
    inner = AvoidingPilot()
    laggy = LaggyPilot(inner, p_repeat=0.8)
    inner.wrapper = laggy
    actions = actions_on(laggy, np.zeros((5000, 9)), seed=2)
    repeats = np.mean(actions[1:] == actions[:-1])
    assert repeats == pytest.approx(0.8, abs=0.02)
    assert actions[0] == 0  # the first action is the inner pilot's


def fatigue_trace(pilot: FatiguePilot, obs: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    pilot.reset(seed=seed)
    actions, bursts = [], []
    for o in obs:
        actions.append(pilot.act(o))
        bursts.append(pilot.in_burst)
    return np.array(actions), np.array(bursts)


def runs_of(flags: np.ndarray) -> list[int]:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], flags.astype(int), [0]])))
    return list(edges[1::2] - edges[::2])


def test_fatigue_pilot_has_bursts_of_swapped_steering():
    expert = HeuristicPilot()
    obs = random_observations(3000, seed=3)
    intended = expert.intended_action(obs)
    fatigue = FatiguePilot(expert, burst_rate=0.01, burst_length=(10, 30))
    actions, bursts = fatigue_trace(fatigue, obs, seed=4)

    lengths = runs_of(bursts)
    assert len(lengths) >= 5  # bursts exist
    assert all(10 <= n <= 30 for n in lengths[:-1])  # the last one may be cut by the end of the trace
    np.testing.assert_array_equal(actions[~bursts], intended[~bursts])
    np.testing.assert_array_equal(actions[bursts], SWAP_SIDES[intended[bursts]])
    steering = np.isin(intended[bursts], [FIRE_LEFT, FIRE_RIGHT])
    assert steering.any() and np.all(actions[bursts][steering] != intended[bursts][steering])
    assert fatigue.n_bursts == len(lengths)


def test_fatigue_bursts_become_more_frequent_when_fatigue_grows():
    obs = random_observations(2000, seed=5)
    rested = FatiguePilot(HeuristicPilot(), burst_rate=0.002, burst_length=(5, 5))
    tiring = FatiguePilot(HeuristicPilot(), burst_rate=0.002, burst_length=(5, 5), fatigue_growth=0.01)
    _, rested_bursts = fatigue_trace(rested, obs, seed=6)
    _, tiring_bursts = fatigue_trace(tiring, obs, seed=6)
    assert tiring.n_bursts > 3 * max(rested.n_bursts, 1)
    assert tiring_bursts[1000:].sum() > tiring_bursts[:1000].sum()  # more of them late in the episode
    assert tiring.current_rate() > rested.current_rate()


def test_fatigue_mirror_mode_steers_toward_the_mirrored_target():
    expert = HeuristicPilot()
    obs = random_observations(2000, seed=7)
    fatigue = FatiguePilot(expert, burst_rate=0.02, mode="mirror")
    actions, bursts = fatigue_trace(fatigue, obs, seed=8)
    mirrored = obs.astype(np.float64)
    mirrored[:, 8] = 2 * mirrored[:, 0] - mirrored[:, 8]
    assert bursts.sum() > 100
    np.testing.assert_array_equal(actions[bursts], expert.intended_action(mirrored[bursts]))
    np.testing.assert_array_equal(actions[~bursts], expert.intended_action(obs[~bursts]))


def test_biased_pilot_knowledge_is_the_inner_pilot_at_a_shifted_target():
    expert = HeuristicPilot()
    biased = BiasedPilot(expert, bias=0.3)
    obs = random_observations(500, seed=9)
    original = obs.copy()
    shifted = obs.astype(np.float64)
    shifted[:, 8] += 0.3
    np.testing.assert_array_equal(biased.intended_action(obs), expert.intended_action(shifted))
    np.testing.assert_array_equal(actions_on(biased, obs), expert.intended_action(shifted))
    assert np.any(biased.intended_action(obs) != expert.intended_action(obs))
    np.testing.assert_array_equal(obs, original)  # the caller's observations are not modified


def test_biased_pilot_lands_beside_the_target(env):
    biased = BiasedPilot(HeuristicPilot(), bias=0.35)
    for seed in (11, 12, 13):
        obs, _ = env.reset(seed=seed, options={"target_x": 0.0})
        biased.reset(seed=seed)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(biased.act(obs))
            done = terminated or truncated
        assert info["outcome"] == "landed_off_target"
        assert obs[0] == pytest.approx(0.35, abs=0.12)


# ---------------------------------------------------------------------------------------------- seeding
@pytest.mark.parametrize("index", [2, 3, 4, 7, 11], ids=lambda i: f"volunteer_{i + 1:02d}")
def test_same_seed_gives_the_same_actions(env, index):
    first = run_episode(volunteer_population()[index], env, seed=21)
    again = run_episode(volunteer_population()[index], env, seed=21)
    assert first.actions == again.actions


def test_different_seeds_give_different_mistakes():
    obs = random_observations(300)
    noisy = NoisyPilot(HeuristicPilot(), 0.3)
    assert np.any(actions_on(noisy, obs, seed=1) != actions_on(noisy, obs, seed=2))


def test_nested_wrappers_draw_independent_random_numbers():
    seeds = spawn_seeds(123, 2)
    assert len(set(seeds)) == 2 and spawn_seeds(123, 2) == seeds
    assert spawn_seeds(None, 2) == [None, None]
    # If both layers drew the same stream, a noisy-on-laggy pilot would lag exactly when it is noisy.
    inner = LaggyPilot(CyclingPilot(), 0.5)
    pilot = NoisyPilot(inner, 0.5)
    pilot.reset(seed=0)
    assert pilot.rng.random() != inner.rng.random()


# ---------------------------------------------------------------------------------------------- populations
def read_measurement() -> list[dict]:
    with RESULTS.open() as f:
        return list(csv.DictReader(f))


def test_pilot_population_has_ten_named_pilots_with_distinct_knowledge():
    pilots = pilot_population()
    assert len(pilots) == 10
    assert len({p.name for p in pilots}) == 10
    assert all(isinstance(p, KnowledgePilot) for p in pilots)
    obs = random_observations(256, seed=10)
    knowledge = [p.intended_action(obs) for p in pilots]
    for i in range(10):
        for j in range(i + 1, 10):
            assert np.any(knowledge[i] != knowledge[j]), (pilots[i].name, pilots[j].name)


def test_pilot_population_is_graded_from_poor_to_good():
    rows = [r for r in read_measurement() if r["population"] == "pilots"]
    assert [r["pilot"] for r in rows] == [p.name for p in pilot_population()]
    assert all(int(r["n_episodes"]) >= 200 for r in rows)
    success = [float(r["success_rate"]) for r in rows]
    assert max(success) >= 0.8 and max(success) - min(success) >= 0.4
    assert success[0] == max(success)  # listed best first


def test_population_best_and_worst_pilots_differ_on_a_small_sample(env):
    pilots = pilot_population()
    best = [run_episode(pilots[0], env, seed=300 + k).is_success for k in range(5)]
    worst = [run_episode(pilots[-1], env, seed=300 + k).is_success for k in range(5)]
    assert np.mean(best) - np.mean(worst) >= 0.4


def test_population_pilots_survive_pickling_with_their_knowledge():
    # HRLPC.save pickles the constraints, and with them the pilots.
    obs = random_observations(32, seed=11)
    for pilot in pilot_population():
        copy = pickle.loads(pickle.dumps(pilot))
        assert copy.name == pilot.name
        np.testing.assert_array_equal(copy.intended_action(obs), pilot.intended_action(obs))


def test_volunteer_population_has_twelve_varied_humans():
    volunteers = volunteer_population()
    assert len(volunteers) == 12
    names = [v.name for v in volunteers]
    assert len(set(names)) == 12 and all(n.startswith("volunteer_") for n in names)
    assert all(isinstance(v, Pilot) for v in volunteers)
    kinds = {type(v).__name__ for v in volunteers}
    assert {"NoisyPilot", "LaggyPilot", "FatiguePilot"} <= kinds
    rows = [r for r in read_measurement() if r["population"] == "volunteers"]
    assert [r["pilot"] for r in rows] == names
    success = [float(r["success_rate"]) for r in rows]
    assert max(success) >= 0.8 and min(success) <= 0.2  # some good, some poor


# ---------------------------------------------------------------------------------------------- keyboard
def test_keyboard_pilot_follows_synthetic_arrow_key_events(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    import pygame

    pilot = KeyboardPilot()
    pilot.reset()
    obs = np.zeros(9, dtype=np.float32)

    def press(key: int, down: bool = True) -> int:
        pygame.event.post(pygame.event.Event(pygame.KEYDOWN if down else pygame.KEYUP, key=key))
        return pilot.act(obs)

    try:
        assert pilot.act(obs) == NOOP
        assert press(pygame.K_UP) == FIRE_MAIN
        assert pilot.act(obs) == FIRE_MAIN  # still held
        assert press(pygame.K_LEFT) == FIRE_LEFT  # the key pressed last wins
        assert press(pygame.K_LEFT, down=False) == FIRE_MAIN
        assert press(pygame.K_UP, down=False) == NOOP
        assert press(pygame.K_RIGHT) == FIRE_RIGHT
        assert press(pygame.K_a) == FIRE_RIGHT  # other keys are ignored
        assert not pilot.quit_requested
        assert press(pygame.K_ESCAPE) == NOOP
        assert pilot.quit_requested
        pilot.reset()
        assert not pilot.quit_requested and pilot.act(obs) == NOOP
        pygame.event.post(pygame.event.Event(pygame.QUIT))
        pilot.act(obs)
        assert pilot.quit_requested
    finally:
        pilot.close()


def module_level_imports(path: Path) -> set[str]:
    """Modules imported when ``path`` is imported (imports inside functions and methods excluded)."""
    names: set[str] = set()
    pending = list(ast.parse(path.read_text()).body)
    while pending:
        node = pending.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            continue
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module.split(".")[0])
        pending.extend(ast.iter_child_nodes(node))
    return names


class QuittingPilot(CyclingPilot):
    """A stub person who closes the window after 5 steps."""

    quit_requested = False

    def act(self, obs: np.ndarray) -> int:
        self.quit_requested = self.t >= 5
        return super().act(obs)


def test_run_episode_stops_when_the_pilot_requests_quit(env):
    result = run_episode(QuittingPilot(), env, seed=0)
    assert result.outcome == "quit"
    assert result.steps == 5 and not result.is_success


def test_the_pilots_package_imports_pygame_only_when_a_keyboard_pilot_is_made():
    # (``import sb3_hrlpc`` may still bring pygame in through gymnasium's box2d package.)
    package = Path(sb3_hrlpc.pilots.__file__).parent
    files = sorted(package.glob("*.py"))
    assert len(files) >= 6
    for path in files:
        assert "pygame" not in module_level_imports(path), path.name
    assert "pygame" in {n.split(".")[0] for n in _imports_anywhere(package / "keyboard.py")}


def _imports_anywhere(path: Path) -> set[str]:
    return {
        alias.name
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.Import)
        for alias in node.names
    }


def test_heuristic_bank_computes_every_population_pilot_at_once_exactly():
    from sb3_hrlpc.pilots import SensorPilot
    from sb3_hrlpc.pilots.heuristic import HeuristicBank

    obs = np.random.default_rng(3).uniform(-1.5, 1.5, size=(3000, 9))
    obs[:, 6:8] = obs[:, 6:8] > 0.7
    for population in (pilot_population(), volunteer_population()):
        bank = HeuristicBank.from_models(population)
        actions = bank.intended_actions(obs)
        assert actions.shape == (len(population), len(obs))
        for row, pilot in zip(actions, population):
            np.testing.assert_array_equal(row, pilot.intended_action(obs))
    assert HeuristicBank.from_models([HeuristicPilot(), SensorPilot()]) is None


def test_bayesian_decoder_likelihood_is_the_same_with_and_without_the_bank():
    from sb3_hrlpc.shared_control.intent import BayesianIntentDecoder

    decoder = BayesianIntentDecoder(pilot_population(), repeat_probability=0.5)
    assert decoder._bank is not None
    obs = np.random.default_rng(4).uniform(-1, 1, size=(7, 12))
    obs[:, 8:] = np.eye(4)[np.arange(7) % 4]
    fast = decoder.likelihood(obs, np.arange(7) % 4)
    decoder._bank = None
    np.testing.assert_array_equal(fast, decoder.likelihood(obs, np.arange(7) % 4))


# ------------------------------------------------------------------------------------------ action preferences
def every_population_pilot():
    return [*pilot_population(), *flawed_pilot_population(), *volunteer_population()]


def test_preferences_argmax_is_exactly_the_intended_action_for_every_knowledge_pilot():
    obs = random_observations(2000, seed=21)
    touching = obs.copy()
    touching[:, 6] = 1.0  # a leg down: turn is 0, so left, right and (threshold 0) noop tie
    zero_threshold = HeuristicPilot("zero", threshold=0.0)
    pilots = [*every_population_pilot(), SensorPilot(), zero_threshold, NoisyPilot(SensorPilot(), 0.2)]
    pilots = [p for p in pilots if isinstance(p, KnowledgePilot)]
    assert len(pilots) > 20
    for pilot in pilots:
        assert isinstance(pilot, PreferencePilot), pilot.name
        for batch in (obs, touching):
            scores = pilot.action_preferences(batch)
            assert scores.shape == (len(batch), 4) and scores.dtype == np.float64
            np.testing.assert_array_equal(scores.argmax(axis=1), pilot.intended_action(batch), err_msg=pilot.name)
        single = pilot.action_preferences(obs[0])
        assert single.shape == (4,) and int(single.argmax()) == int(pilot.intended_action(obs[0]))


def test_heuristic_preferences_score_each_action_by_the_command_that_selects_it():
    pilot = HeuristicPilot("h", threshold=0.07)
    obs = random_observations(500, seed=22)
    turn, lift = heuristic_commands(obs.astype(np.float64), **pilot.gains)
    scores = pilot.action_preferences(obs)
    # apart from the one-ulp tie-breaks, noop scores the threshold, left +turn, main lift, right -turn
    np.testing.assert_allclose(scores, np.column_stack([np.full(500, 0.07), turn, lift, -turn]), rtol=1e-12)
    falling = np.array([0.0, 0.3, 0.0, -0.5, 0.0, 0.0, 0.0, 0.0, 0.0])  # falling fast, low: main engine first
    assert np.argsort(-pilot.action_preferences(falling))[0] == FIRE_MAIN


def test_ties_are_broken_toward_the_intended_action_and_nothing_else_changes():
    scores = np.array([[1.0, 2.0, 2.0, 0.0], [3.0, 1.0, 0.0, 0.0]])
    fixed = break_ties_toward(scores.copy(), np.array([2, 0]))
    assert fixed.argmax(axis=1).tolist() == [2, 0]
    assert fixed[0, 2] > 2.0 and fixed[0, 2] == np.nextafter(2.0, np.inf)
    np.testing.assert_array_equal(np.delete(fixed[0], 2), [1.0, 2.0, 0.0])
    np.testing.assert_array_equal(fixed[1], scores[1])


def test_wrappers_delegate_preferences_and_the_biased_pilot_applies_its_bias():
    obs = random_observations(300, seed=23).astype(np.float64)
    inner = HeuristicPilot("h", sink_gain=0.6)
    for wrapper in (NoisyPilot(inner, 0.3), LaggyPilot(inner, 0.8), FatiguePilot(inner, 0.5)):
        np.testing.assert_array_equal(wrapper.action_preferences(obs), inner.action_preferences(obs))
    shifted = obs.copy()
    shifted[:, 8] += 0.2
    np.testing.assert_array_equal(BiasedPilot(inner, 0.2).action_preferences(obs), inner.action_preferences(shifted))
    assert not hasattr(NoisyPilot(KeyboardPilot(open_window=False), 0.1), "action_preferences")


# ---------------------------------------------------------------------------------- the flawed population
def test_flawed_population_has_five_distinct_pilots_none_of_which_knows_the_expert_policy(env):
    flawed = flawed_pilot_population()
    assert len(flawed) == 5 and len({p.name for p in flawed}) == 5
    assert all(isinstance(p, HeuristicPilot) and isinstance(p, PreferencePilot) for p in flawed)
    # on the expert's own states, every flawed pilot disagrees with the expert often, and they differ pairwise
    expert, states = HeuristicPilot(), []
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        for _ in range(300):
            states.append(obs)
            obs, _, terminated, truncated, _ = env.step(expert.act(obs))
            if terminated or truncated:
                break
    states = np.array(states)
    expert_actions = expert.intended_action(states)
    knowledge = [p.intended_action(states) for p in flawed]
    for pilot, actions in zip(flawed, knowledge):
        assert np.mean(actions != expert_actions) > 0.05, pilot.name
    for i in range(5):
        for j in range(i + 1, 5):
            assert np.mean(knowledge[i] != knowledge[j]) > 0.05, (flawed[i].name, flawed[j].name)
    # together they propose more actions per state than any of them alone
    union = np.zeros((len(states), 4), dtype=bool)
    union[np.arange(len(states))[:, None], np.stack(knowledge, axis=1)] = True
    assert union.sum(axis=1).mean() > 1.5


def test_flawed_population_measurement_lists_it_in_order_with_no_good_pilot():
    with FLAWED_RESULTS.open() as f:
        rows = list(csv.DictReader(f))
    assert [r["pilot"] for r in rows] == [p.name for p in flawed_pilot_population()]
    assert all(int(r["n_episodes"]) >= 200 for r in rows)
    success = [float(r["success_rate"]) for r in rows]
    assert success[0] == max(success) <= 0.65 and min(success) <= 0.05


def test_make_pilot_rebuilds_every_named_pilot_with_the_same_knowledge():
    obs = random_observations(256, seed=24)
    names = [spec.name for spec in ALL_SPECS]
    assert len(names) == len(set(names)) == 27
    for pilot in every_population_pilot():
        rebuilt = make_pilot(pilot.name)
        assert rebuilt is not pilot and type(rebuilt) is type(pilot) and rebuilt.name == pilot.name
        if isinstance(pilot, KnowledgePilot):
            np.testing.assert_array_equal(rebuilt.action_preferences(obs), pilot.action_preferences(obs))
    with pytest.raises(KeyError, match="pilot_01_expert"):
        make_pilot("pilot_99_unknown")


def test_a_pilots_name_where_the_pilot_is_needed_says_to_make_the_pilot():
    from sb3_hrlpc.constraints import PilotConstraint, graded_constraint_family
    from sb3_hrlpc.envs import LunarLanderTarget, SharedAutonomyEnv
    from sb3_hrlpc.shared_control.evaluation import named_pilots
    from sb3_hrlpc.shared_control.intent import IntentDataset

    for build in (
        lambda: graded_constraint_family(["pilot_01_expert"]),
        lambda: PilotConstraint(["pilot_01_expert"]),
        lambda: named_pilots(["volunteer_01_steady"]),
        lambda: SharedAutonomyEnv(LunarLanderTarget(), "volunteer_01_steady"),
    ):
        with pytest.raises(TypeError, match=r"make_pilot\(name\)"):
            build()
    with pytest.raises(TypeError, match=r"got the path 'flights.jsonl': read the file first"):
        IntentDataset.from_flights("flights.jsonl")
