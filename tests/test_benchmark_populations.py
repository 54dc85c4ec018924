"""The benchmark populations and shared settings (benchmarks/beyond_pilots.py, outside_flawed.py, settings.py)."""

import numpy as np
import pytest

from benchmarks.beyond_pilots import RunSpec, build_model, population_constraints
from benchmarks.outside_flawed import OUTSIDE_FLAWS, VectorOutsideExpert, outside_flawed_population
from benchmarks.outside_pilots import OutsideExpert
from benchmarks.settings import PAPER_PEER_KWARGS, PEER_KWARGS, hrlpc_kwargs, qrdqn_kwargs
from sb3_hrlpc.constraints import DemonstrationConstraint, SafetyConstraint, Unconstrained
from sb3_hrlpc.constraints.pilot import probe_observations
from sb3_hrlpc.pilots.base import PreferencePilot


def test_the_vectorised_outside_expert_is_gymnasiums_heuristic_steered_to_the_target():
    obs = probe_observations(1000)
    expected = np.array([OutsideExpert().act(o) for o in obs])
    np.testing.assert_array_equal(VectorOutsideExpert().intended_action(obs), expected)


def test_each_outside_flawed_pilot_prefers_its_intended_action_and_differs_from_the_expert():
    obs = probe_observations(1000)
    expert = VectorOutsideExpert().intended_action(obs)
    pilots = outside_flawed_population()
    assert [p.name for p in pilots] == list(OUTSIDE_FLAWS)
    for pilot in pilots:
        assert isinstance(pilot, PreferencePilot)
        actions = pilot.intended_action(obs)
        np.testing.assert_array_equal(pilot.action_preferences(obs).argmax(axis=1), actions)
        assert (actions != expert).any(), pilot.name


def test_the_outside_population_gets_calibrated_sets_of_one_and_a_half_actions():
    family = population_constraints("outside")
    obs = probe_observations()
    singles = [c for c in family if "~" in c.name and not c.name.startswith("all_pilots")]
    assert len(singles) == len(OUTSIDE_FLAWS)
    mean_size = np.mean([c.mask(obs).sum(axis=1).mean() for c in singles])
    assert mean_size == pytest.approx(1.5, abs=0.05)


def test_the_demonstrations_population_has_one_member_set_per_pilot():
    family = population_constraints("demonstrations", flights=1)
    assert isinstance(family[0], Unconstrained) and isinstance(family[1], SafetyConstraint)
    demos = family[2:]
    assert all(isinstance(c, DemonstrationConstraint) for c in demos)
    assert len(demos) == 10 and len({c.name for c in demos}) == 10
    assert [c.top_k for c in demos] == [1, 2] * 5


def test_shared_settings_are_the_tuned_learner_and_qrdqn_takes_quantiles_in_policy_kwargs():
    assert PEER_KWARGS["gamma"] == 0.995 and PAPER_PEER_KWARGS["learning_rate"] == 1e-4
    assert "n_quantiles" not in PEER_KWARGS and "policy_kwargs" not in PEER_KWARGS
    assert qrdqn_kwargs("paper")["policy_kwargs"] == dict(net_arch=[128, 128], n_quantiles=25)
    assert hrlpc_kwargs()["n_quantiles"] == 25


def test_the_rainbow_style_learner_is_hrlpc_with_one_unconstrained_member_and_the_rainbow_parts():
    model = build_model(RunSpec("Rainbow-style", 0, 100, 100, 1, 0))
    assert [m.name for m in model.members] == ["unconstrained"]
    assert model.double_q and model.dueling and model.n_steps == 3


@pytest.mark.slow
def test_the_copilots_benchmark_flies_a_copilot_on_each_learner_with_fidelity(tmp_path):
    import pandas as pd

    from benchmarks import copilots

    copilots.main(["--timesteps", "300", "--seeds", "0", "--episodes", "1", "--out", str(tmp_path)])
    table = pd.read_csv(tmp_path / "copilots.csv")
    assert set(table["learner"]) == set(copilots.LEARNERS)
    assert {"pilot alone", "HRLPC", "QRDQN", "Rainbow-style", "Rainbow-style alone (told the target)"} <= set(
        table["mode"]
    )
    assert table["fidelity"].between(0, 1).all()
    assert "| Rainbow-style |" in (tmp_path / "copilots.md").read_text()


def test_combined_runs_average_seeds_per_checkpoint_and_compare_areas_with_qrdqn(tmp_path):
    import pandas as pd

    from benchmarks import combine_runs

    def rows(algorithm, seed, successes):
        return [
            dict(population="outside", algorithm=algorithm, seed=seed, timestep_bin=step, success=s, command="c")
            for step, s in zip((100, 200), successes)
        ]

    pd.DataFrame(rows("HRLPC", 0, (1.0, 1.0)) + rows("HRLPC", 1, (0.0, 1.0))).to_csv(tmp_path / "a.csv", index=False)
    pd.DataFrame(rows("QRDQN", 0, (0.0, 0.5))).to_csv(tmp_path / "b.csv", index=False)
    combine_runs.main([str(tmp_path / "a.csv"), str(tmp_path / "b.csv"), "--out", str(tmp_path / "c.md")])
    text = (tmp_path / "c.md").read_text()
    assert "| HRLPC | 100 | 2 | 0.50 [0.00, 1.00] | 1.00 0.00 |" in text
    # trapezoids from 0 at step 0: HRLPC (100 * 0.25 + 100 * 0.75) / 200 = 0.5, QRDQN (0 + 100 * 0.25) / 200 = 0.125
    assert "HRLPC: area under the mean curve 0.500, 4.00x QRDQN's" in text
