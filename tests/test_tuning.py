import dataclasses
import multiprocessing
import pathlib
import time
import uuid
import warnings

import optuna
import pytest
from optuna.storages import InMemoryStorage, JournalStorage, RDBStorage
from optuna.trial import TrialState

import sb3_hrlpc.tuning.objective as objective_module
from sb3_hrlpc import MaskableQRDQN, SharedControlPolicy
from sb3_hrlpc.constraints.base import Unconstrained
from sb3_hrlpc.envs import LunarLanderTarget
from sb3_hrlpc.pilots import HeuristicPilot, NoisyPilot
from sb3_hrlpc.shared_control.config import CopilotConfig
from sb3_hrlpc.shared_control.intent import PriorMeanDecoder
from sb3_hrlpc.tuning import (
    BASELINE_ATTR,
    FlatStudyWarning,
    NoiseWarning,
    SharedControlObjective,
    StudySettings,
    TrialSettings,
    all_trials_score_the_same,
    baseline_trial,
    best_shared_control,
    best_trial,
    compare_with_baseline,
    create_study,
    describe_decoder,
    make_storage,
    pareto_front,
    pick_trade_off,
    plot_pareto_front,
    shared_control_score,
    trial_counts,
    trials_frame,
    tune_alpha_beta,
    tune_copilot,
    tune_trade_off,
)
from sb3_hrlpc.tuning.storage import RetryStaleTrialCallback

optuna.logging.set_verbosity(optuna.logging.WARNING)

#: cheap evaluation: 2 episodes of at most 60 steps per pilot
TRIALS = TrialSettings(n_episodes=2, n_envs=2, env_kwargs={"max_episode_steps": 60})
#: a copilot whose decoder costs nothing
PRIOR = CopilotConfig(decoder=PriorMeanDecoder)
FAST = {"copilot": PRIOR, "trials": TRIALS}


def where(**settings):
    """The StudySettings of ``settings``."""
    return StudySettings(**settings)


def make_model():
    return MaskableQRDQN(
        "MlpPolicy",
        LunarLanderTarget(),
        constraint=Unconstrained(4),
        policy_kwargs={"net_arch": [16], "n_quantiles": 5},
        buffer_size=1000,
        learning_starts=0,
        seed=0,
    )


def make_pilots():
    return [HeuristicPilot("expert"), NoisyPilot(HeuristicPilot(), 0.3, name="noisy")]


@pytest.fixture(scope="module")
def model():
    return make_model()


@pytest.fixture(scope="module")
def pilots():
    return make_pilots()


def test_study_on_sqlite_runs_every_trial_and_keeps_the_best_thresholds_in_range(model, pilots, tmp_path):
    storage = f"sqlite:///{tmp_path / 'tuning.db'}"
    ranges = dataclasses.replace(TRIALS, alpha_range=(0.2, 0.8), beta_range=(0.1, 0.4))
    study = tune_alpha_beta(model, pilots, 4, PRIOR, ranges, StudySettings(storage=storage, pruner="none"))
    assert study.direction == optuna.study.StudyDirection.MAXIMIZE
    assert [t.state for t in study.trials] == [TrialState.COMPLETE] * 4
    assert 0.2 <= study.best_params["alpha"] <= 0.8 and 0.1 <= study.best_params["beta"] <= 0.4
    for trial in study.trials:
        attrs = trial.user_attrs
        assert 0 <= attrs["win_rate"] <= 1 and 0 <= attrs["crash_rate"] <= 1
        assert set(attrs["pilot_win_rates"]) == {"expert", "noisy"} and attrs["pilots_done"] == 2
        assert trial.value == pytest.approx(attrs["win_rate"] - 1.0 * attrs["crash_rate"])
        assert sorted(trial.intermediate_values) == [0, 1]  # one report per pilot
    # the study is on disk: reopening it finds the same trials
    assert len(optuna.load_study(study_name=study.study_name, storage=storage).trials) == 4
    policy = best_shared_control(study, model, intent=PriorMeanDecoder())
    assert isinstance(policy, SharedControlPolicy) and policy.rule == "hrlpc"
    assert (policy.alpha, policy.beta) == (best_trial(study).params["alpha"], best_trial(study).params["beta"])


def test_default_storage_is_a_sqlite_file_in_the_given_folder(tmp_path):
    study = create_study("default", folder=tmp_path / "runs")
    assert (tmp_path / "runs" / "hrlpc_tuning.db").stat().st_size > 0
    assert study.direction == optuna.study.StudyDirection.MAXIMIZE
    assert isinstance(study.sampler, optuna.samplers.TPESampler)
    assert isinstance(study.pruner, optuna.pruners.MedianPruner)


def test_journal_log_file_storage_keeps_the_trials(model, pilots, tmp_path):
    path = tmp_path / "tuning.log"
    assert isinstance(make_storage(path), JournalStorage)
    tune_alpha_beta(model, pilots, 2, study=where(name="journal", storage=str(path), n_jobs=2), **FAST)  # 2 threads
    assert path.stat().st_size > 0
    reopened = create_study("journal", storage=str(path))
    assert len(reopened.trials) == 2 and all(t.state == TrialState.COMPLETE for t in reopened.trials)


def test_runs_with_the_same_study_name_and_storage_share_one_study(model, pilots, tmp_path):
    storage = f"sqlite:///{tmp_path / 'shared.db'}"
    first = tune_alpha_beta(model, pilots, 2, study=where(name="shared", storage=storage, sampler_seed=1), **FAST)
    second = tune_alpha_beta(model, pilots, 2, study=where(name="shared", storage=storage, sampler_seed=2), **FAST)
    assert first.study_name == second.study_name
    assert len(second.trials) == 4 and [t.number for t in second.trials] == [0, 1, 2, 3]
    # a worker that would score differently (other episodes) is refused rather than mixed in
    other = {**FAST, "trials": dataclasses.replace(TRIALS, n_episodes=3)}
    with pytest.raises(ValueError, match="another set-up.*n_episodes"):
        tune_alpha_beta(model, pilots, 1, study=where(name="shared", storage=storage), **other)
    assert len(create_study("shared", storage=storage).trials) == 4
    with pytest.raises(ValueError, match="already exists.*load_if_exists=True"):
        create_study("shared", storage=storage, load_if_exists=False)


def test_running_the_same_tuning_again_draws_new_points(model, pilots, tmp_path, monkeypatch):
    monkeypatch.setattr(objective_module, "evaluate_shared_control", scripted_evaluation(win=lambda p: p.alpha))
    storage = f"sqlite:///{tmp_path / 'rerun.db'}"
    for _ in range(2):  # the same call twice, as the same `hrlpc tune` command run twice
        study = tune_alpha_beta(model, pilots, 3, study=where(name="rerun", storage=storage, pruner="none"), **FAST)
    points = [(t.params["alpha"], t.params["beta"]) for t in study.trials]
    assert len(points) == 6 and len(set(points)) == 6


def test_a_study_run_with_plain_optuna_ships_the_set_up_it_was_tuned_with(model, pilots):
    study = optuna.create_study(direction="maximize")
    reddy = dataclasses.replace(PRIOR, rule="reddy", min_q_range=8.0, cost_memory=0.5)
    objective = SharedControlObjective(model, pilots, reddy, TRIALS)
    study.optimize(objective, n_trials=1)
    tuned = best_shared_control(study, model, intent=PriorMeanDecoder())
    assert (tuned.rule, tuned.min_q_range, tuned.cost_memory) == ("reddy", 8.0, 0.5)
    other = SharedControlObjective(model, pilots, PRIOR, TRIALS)
    with pytest.raises(ValueError, match="another set-up.*rule"):
        study.optimize(other, n_trials=1)  # refused, not mixed in


def test_a_decoder_factory_that_builds_a_fresh_network_each_time_tunes(model, pilots, monkeypatch):
    from sb3_hrlpc.shared_control.intent import LSTMIntentDecoder

    monkeypatch.setattr(objective_module, "evaluate_shared_control", scripted_evaluation(win=lambda p: p.alpha))
    fresh = CopilotConfig(decoder=lambda: LSTMIntentDecoder())  # random weights at each call
    study = tune_alpha_beta(model, pilots, 3, fresh, TRIALS, StudySettings(storage="memory", pruner="none"))
    assert [t.state for t in study.trials] == [TrialState.COMPLETE] * 3


def test_every_trial_flies_the_same_episodes_so_equal_thresholds_score_equally(model, pilots):
    study = create_study("paired", storage="memory", pruner="none")
    for _ in range(2):
        study.enqueue_trial({"alpha": 0.3, "beta": 0.6})
    study.optimize(SharedControlObjective(model, pilots, PRIOR, dataclasses.replace(TRIALS, seed=5)), n_trials=2)
    first, second = study.trials
    assert first.params == second.params
    assert first.value == second.value
    assert first.user_attrs["pilot_win_rates"] == second.user_attrs["pilot_win_rates"]


def test_a_pruner_stops_the_trial_after_the_first_pilot(model, pilots):
    # any score (<= 1) is below this threshold, so the first report prunes
    study = create_study("pruned", storage="memory", pruner=optuna.pruners.ThresholdPruner(lower=2.0))
    study.optimize(SharedControlObjective(model, pilots, **FAST), n_trials=1)
    (trial,) = study.trials
    assert trial.state == TrialState.PRUNED
    assert list(trial.intermediate_values) == [0] and trial.user_attrs["pilots_done"] == 1


class ScriptedResults:
    """What evaluate_shared_control returns, with rates computed from the policy's thresholds."""

    def __init__(self, pilots, **rates):
        self.rows = [{"pilot": name, **rates} for name in pilots]


def scripted_evaluation(win=lambda p: 0.5, fidelity=lambda p: 0.5, crash=lambda p: 0.0):
    """A stand-in for evaluate_shared_control whose rates are functions of the policy (its alpha and beta)."""

    def evaluate(policy, pilots, *args, **kwargs):
        names = list(pilots) if isinstance(pilots, dict) else [p.name for p in pilots]
        return ScriptedResults(names, win_rate=win(policy), fidelity=fidelity(policy), crash_rate=crash(policy))

    return evaluate


def test_median_pruner_prunes_a_trial_whose_running_score_is_below_the_median(model, pilots, monkeypatch):
    class Results:
        def __init__(self, win_rate):
            self.rows = [{"win_rate": win_rate, "crash_rate": 0.0}]

    # scripted scores: the win rate equals alpha, so a low alpha is a poor trial from the first pilot on
    monkeypatch.setattr(objective_module, "evaluate_shared_control", lambda policy, *a, **k: Results(policy.alpha))
    study = create_study("median", storage="memory", pruner="median")
    for alpha in (0.9, 0.8, 0.9, 0.8, 0.9, 0.1):
        study.enqueue_trial({"alpha": alpha, "beta": 0.5})
    study.optimize(SharedControlObjective(model, pilots, **FAST), n_trials=6)
    assert [t.state for t in study.trials] == [TrialState.COMPLETE] * 5 + [TrialState.PRUNED]
    assert study.trials[-1].intermediate_values == {0: pytest.approx(0.1)}


@pytest.mark.parametrize(
    "storage, message",
    [
        ("redis://127.0.0.1:6379", "Unknown storage URL scheme 'redis'"),
        ("postgres://user@127.0.0.1/db", "spells it 'postgresql'"),
        ("sqlite:////no/such/folder/tuning.db", "folder '/no/such/folder' .* does not exist"),
        ("/no/such/folder/tuning.log", "folder '/no/such/folder' of its journal file does not exist"),
        ("tuning.txt", "Cannot tell what kind of Optuna storage"),
        ("postgresql://postgres@127.0.0.1:1/hrlpc", "Connection refused.*database server is running"),
    ],
)
def test_a_broken_storage_is_a_clear_error_without_a_chain(storage, message):
    with pytest.raises(ValueError, match=message) as error:
        create_study("broken", storage=storage)
    # nothing chained above the message: no "During handling of the above exception..." wall of tracebacks
    assert error.value.__cause__ is None
    assert error.value.__context__ is None or error.value.__suppress_context__


def test_a_file_that_is_not_a_database_and_a_missing_driver_are_named(tmp_path):
    (tmp_path / "notes.db").write_text("not a database")
    with pytest.raises(ValueError, match="exists but is not a SQLite database: give another file name"):
        create_study("broken", storage=str(tmp_path / "notes.db"))
    assert (tmp_path / "notes.db").read_text() == "not a database"  # left as it was
    with pytest.raises(ValueError, match=r"pip install asyncpg\)"):  # the driver the URL names, not psycopg2's
        create_study("broken", storage="postgresql+asyncpg://user@127.0.0.1:1/db")


def test_reddy_rule_tunes_alpha_alone(model, pilots):
    study = tune_alpha_beta(model, pilots, 2, dataclasses.replace(PRIOR, rule="reddy"), TRIALS, where(storage="memory"))
    assert all(set(t.params) == {"alpha"} for t in study.trials)
    policy = best_shared_control(study, model, intent=PriorMeanDecoder())
    assert policy.rule == "reddy" and policy.alpha == best_trial(study).params["alpha"]


def test_a_trust_with_reddys_rule_is_refused_before_any_trial(model, pilots):
    from sb3_hrlpc.shared_control import OutcomeTrust

    storage = optuna.storages.InMemoryStorage()
    with pytest.raises(ValueError, match="trust needs the 'hrlpc' rule .* or go without a trust"):
        copilot = dataclasses.replace(PRIOR, rule="reddy", trust=OutcomeTrust())
        tune_alpha_beta(model, pilots, 2, copilot, TRIALS, where(storage=storage))
    assert optuna.get_all_study_summaries(storage) == []  # no study, no trial


def test_tune_copilot_keeps_the_copilots_decoder_and_leaves_it_unchanged(model, pilots, monkeypatch):
    # scripted scores that depend on alpha (the untrained model scores every trial alike, which is the flat case)
    monkeypatch.setattr(objective_module, "evaluate_shared_control", scripted_evaluation(win=lambda p: p.alpha))
    copilot = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=PriorMeanDecoder())
    # scripted rates do not depend on the episodes: many of them make any difference in alpha tell from noise
    fast = {"trials": dataclasses.replace(TRIALS, n_episodes=10**6), "study": where(storage="memory")}
    study, tuned = tune_copilot(copilot, pilots, 2, **fast)
    assert (tuned.alpha, tuned.beta) == (best_trial(study).params["alpha"], best_trial(study).params["beta"])
    assert isinstance(tuned.intent, PriorMeanDecoder) and tuned.intent is not copilot.intent
    assert (copilot.alpha, copilot.beta) == (0.5, 0.5)


def test_a_copilots_override_action_and_cost_budget_are_tuned_with_and_shipped(model, pilots, monkeypatch):
    seen = []

    def record(policy, *args, **kwargs):
        seen.append((policy.override_action, policy.cost_memory))
        return scripted_evaluation(win=lambda p: p.alpha)(policy, *args, **kwargs)

    monkeypatch.setattr(objective_module, "evaluate_shared_control", record)
    options = dict(min_q_range=4.0, override_action="member", cost_memory=0.8)
    copilot = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=PriorMeanDecoder(), **options)
    fast = {"trials": TRIALS, "study": where(storage="memory")}
    study, tuned = tune_copilot(copilot, pilots, 2, **fast)
    assert seen and set(seen) == {("member", 0.8)}  # every trial flew with the copilot's own options
    assert (tuned.override_action, tuned.cost_memory, tuned.min_q_range) == ("member", 0.8, 4.0)
    with pytest.raises(ValueError, match="override_action"):
        SharedControlObjective(model, pilots, CopilotConfig(override_action="nobody"))
    with pytest.raises(ValueError, match="cost_memory"):
        SharedControlObjective(model, pilots, CopilotConfig(cost_memory=1.5))


def test_a_copilots_trust_is_tuned_with_fresh_for_every_trial_and_shipped(model, pilots, monkeypatch):
    from sb3_hrlpc.shared_control import OutcomeTrust

    seen = []

    def record(policy, *args, **kwargs):
        seen.append(policy.trust)
        return scripted_evaluation(win=lambda p: p.alpha)(policy, *args, **kwargs)

    monkeypatch.setattr(objective_module, "evaluate_shared_control", record)
    trust = OutcomeTrust(beta=0.85, min_q_range=2.0, patience=4)
    copilot = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=PriorMeanDecoder(), trust=trust)
    fast = {"trials": TRIALS, "study": where(storage="memory")}
    study, tuned = tune_copilot(copilot, pilots, 2, **fast)
    assert seen and all(t.to_dict() == trust.to_dict() for t in seen)  # every trial flew with the copilot's trust
    trial_trusts = {id(t) for t in seen}
    assert len(trial_trusts) == 2 and id(trust) not in trial_trusts  # a fresh one per trial, never the copilot's
    assert tuned.trust.to_dict() == trust.to_dict() and tuned.trust is not trust
    with pytest.raises(TypeError, match="OutcomeTrust"):
        SharedControlObjective(model, pilots, CopilotConfig(trust={"beta": 0.9}))


def test_a_q_range_floor_range_is_tuned_and_shipped_and_a_fixed_floor_is_kept(model, pilots, monkeypatch):
    by_floor = scripted_evaluation(win=lambda p: p.min_q_range / 10)
    monkeypatch.setattr(objective_module, "evaluate_shared_control", by_floor)
    floors = dataclasses.replace(TRIALS, min_q_range=(1.0, 9.0))
    study = tune_alpha_beta(model, pilots, 3, PRIOR, floors, StudySettings(storage="memory", pruner="none"))
    assert all(1.0 <= t.params["min_q_range"] <= 9.0 for t in study.trials)
    policy = best_shared_control(study, model, intent=PriorMeanDecoder())
    assert policy.min_q_range == study.best_params["min_q_range"] == max(t.params["min_q_range"] for t in study.trials)
    # a copilot's own floor is kept when only alpha and beta are tuned
    monkeypatch.setattr(objective_module, "evaluate_shared_control", scripted_evaluation(win=lambda p: p.alpha))
    copilot = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=PriorMeanDecoder(), min_q_range=4.0)
    fast = {"trials": TRIALS, "study": where(storage="memory")}
    study, tuned = tune_copilot(copilot, pilots, 2, **fast)
    assert "min_q_range" not in study.best_params and tuned.min_q_range == 4.0
    with pytest.raises(ValueError, match="min_q_range"):
        SharedControlObjective(model, pilots, PRIOR, TrialSettings(min_q_range=(5.0, 1.0)))


def test_bad_settings_are_clear_errors(model, pilots):
    with pytest.raises(ValueError, match="no completed trial"):
        best_shared_control(create_study("empty", storage="memory"), model)
    with pytest.raises(ValueError, match="alpha_range"):
        SharedControlObjective(model, pilots, PRIOR, TrialSettings(alpha_range=(0.5, 1.5)))
    with pytest.raises(ValueError, match="crash_weight"):
        SharedControlObjective(model, pilots, crash_weight=-1)
    with pytest.raises(ValueError, match="Unknown sampler"):
        create_study("x", storage="memory", sampler="grid-search")
    assert shared_control_score(0.5, 0.25, crash_weight=2.0) == pytest.approx(0.0)


def test_tuning_with_the_default_decoder_ships_the_decoder_it_tuned(model, pilots):
    # one definition of the default decoder: the objective's is the one SharedControlPolicy builds by default
    objective = SharedControlObjective(model, pilots)
    assert describe_decoder(objective.intent_factory()) == describe_decoder(SharedControlPolicy(model, 0.5, 0.5).intent)
    fast = {"trials": dataclasses.replace(TRIALS, n_episodes=1), "study": where(storage="memory", pruner="none")}
    tuned = tune_alpha_beta(model, pilots, 1, **fast)  # CopilotConfig(): the default decoder
    policy = best_shared_control(tuned, model)
    assert describe_decoder(policy.intent) == tuned.user_attrs["objective"]["intent"]
    assert tuned.user_attrs["objective"]["intent"]["config"]["repeat_probability"] == 0.5


def test_a_study_tuned_with_another_decoder_does_not_silently_ship_the_default(model, pilots):
    study = tune_alpha_beta(model, pilots, 1, study=where(storage="memory", pruner="none"), **FAST)  # PriorMeanDecoder
    with pytest.raises(ValueError, match="PriorMeanDecoder.*pass that decoder as intent"):
        best_shared_control(study, model)
    with pytest.warns(UserWarning, match="not the one the study"):
        best_shared_control(study, model, intent=ConstantIntent())
    assert isinstance(best_shared_control(study, model, intent=PriorMeanDecoder()).intent, PriorMeanDecoder)


class ConstantIntent:
    """A decoder that is not an IntentDecoder (no to_dict): described by its class name."""

    def initial_state(self, n_envs):
        return None

    def step(self, obs, state, episode_start):
        return [0.0] * len(obs), state


# ---------------------------------------------------------------------------- flat studies, the trade-off study
def test_a_study_where_every_trial_scores_the_same_is_flagged_and_tunes_nothing(model, pilots, monkeypatch):
    monkeypatch.setattr(objective_module, "evaluate_shared_control", scripted_evaluation())  # the same rates always
    with pytest.warns(FlatStudyWarning, match="scored the same"):
        study = tune_alpha_beta(model, pilots, 3, study=where(storage="memory", pruner="none"), **FAST)
    assert all_trials_score_the_same(study)
    copilot = SharedControlPolicy(model, alpha=0.42, beta=0.17, intent=PriorMeanDecoder())
    with pytest.warns(FlatStudyWarning):
        _, tuned = tune_copilot(copilot, pilots, 3, trials=TRIALS, study=where(storage="memory", pruner="none"))
    assert (tuned.alpha, tuned.beta) == (0.42, 0.17)  # not a random draw presented as tuned
    monkeypatch.setattr(objective_module, "evaluate_shared_control", scripted_evaluation(win=lambda p: p.alpha))
    assert not all_trials_score_the_same(tune_alpha_beta(model, pilots, 3, study=where(storage="memory"), **FAST))
    repeated = create_study("repeated", storage="memory", pruner="none")
    for _ in range(2):  # one point tried twice (a retried trial, a rerun): equal scores say nothing about alpha
        repeated.enqueue_trial({"alpha": 0.3, "beta": 0.6})
    repeated.optimize(SharedControlObjective(model, pilots, **FAST), n_trials=2)
    assert not all_trials_score_the_same(repeated)


def test_trade_off_study_picks_the_most_faithful_trial_near_the_best_win_rate(model, pilots, monkeypatch):
    # win rate = alpha, fidelity = 1 - alpha, crash rate = beta: a pure trade-off, crashes limited to 0.3
    rates = scripted_evaluation(win=lambda p: p.alpha, fidelity=lambda p: 1 - p.alpha, crash=lambda p: p.beta)
    monkeypatch.setattr(objective_module, "evaluate_shared_control", rates)
    storage = InMemoryStorage()
    study = create_study("trade", storage=storage, directions=["maximize", "maximize"])
    for alpha, beta in ((0.95, 0.9), (0.9, 0.1), (0.88, 0.2), (0.8, 0.0), (0.3, 0.0)):
        study.enqueue_trial({"alpha": alpha, "beta": beta})
    study = tune_trade_off(model, pilots, 5, 0.3, study=where(name="trade", storage=storage), **FAST)
    assert [d.name for d in study.directions] == ["MAXIMIZE", "MAXIMIZE"]
    assert study.trials[0].user_attrs["constraint"] == [pytest.approx(0.9 - 0.3)]  # infeasible: crashes too often
    if hasattr(study.trials[0], "constraints"):  # optuna >= 5: the sampler reads the trial's own constraint
        assert list(study.trials[0].constraints.values()) == [pytest.approx(0.6)]
    front = pareto_front(study)
    assert list(front["number"]) == [1, 2, 3, 4]  # the infeasible trial 0 is left out, the others trade off
    # the best feasible win rate is 0.9; within 0.05 of it, 0.88 keeps the human's action more often
    assert pick_trade_off(study).params == {"alpha": 0.88, "beta": 0.2}
    assert pick_trade_off(study, win_tolerance=0.0).params == {"alpha": 0.9, "beta": 0.1}
    assert pick_trade_off(study, win_tolerance=0.1).params == {"alpha": 0.8, "beta": 0.0}
    copilot = best_shared_control(study, model, intent=PriorMeanDecoder())
    assert (copilot.alpha, copilot.beta) == (0.88, 0.2)
    assert trial_counts(study)["complete"] == 5


def test_without_a_crash_limit_the_crash_rate_is_a_third_objective(model, pilots, monkeypatch, tmp_path):
    rates = scripted_evaluation(win=lambda p: p.alpha, fidelity=lambda p: 1 - p.alpha, crash=lambda p: p.beta)
    monkeypatch.setattr(objective_module, "evaluate_shared_control", rates)
    storage = InMemoryStorage()
    study = create_study("three", storage=storage, directions=["maximize", "maximize", "minimize"])
    for alpha, beta in ((0.9, 0.5), (0.9, 0.1), (0.5, 0.0)):
        study.enqueue_trial({"alpha": alpha, "beta": beta})
    study = tune_trade_off(model, pilots, 3, study=where(name="three", storage=storage), **FAST)
    assert [d.name for d in study.directions] == ["MAXIMIZE", "MAXIMIZE", "MINIMIZE"]
    assert study.trials[1].values == [0.9, pytest.approx(0.1), 0.1]
    assert list(pareto_front(study)["number"]) == [1, 2]  # trial 0 crashes more than trial 1 for the same rest
    assert plot_pareto_front(study, tmp_path / "front.png").stat().st_size > 1000
    with pytest.raises(ValueError, match="one objective"):
        pick_trade_off(tune_alpha_beta(model, pilots, 1, study=where(storage="memory"), **FAST))
    with pytest.raises(ValueError, match="cannot share a name"):
        create_study("three", storage=storage)  # a score study under a trade-off study's name


def test_database_storages_get_a_heartbeat_that_retries_dead_workers_trials(model, pilots, tmp_path):
    storage = make_storage(tmp_path / "beat.db")
    assert isinstance(storage, RDBStorage) and storage.heartbeat_interval == 60
    assert isinstance(storage.get_heartbeat_stale_trial_callback(), RetryStaleTrialCallback)
    assert make_storage(tmp_path / "beat.db", heartbeat_interval=2, grace_period=5).grace_period == 5
    assert make_storage(tmp_path / "off.db", heartbeat_interval=None).heartbeat_interval is None
    with pytest.raises(ValueError, match="grace_period .* must be longer than heartbeat_interval"):
        make_storage(tmp_path / "beat.db", heartbeat_interval=10, grace_period=5)
    with pytest.raises(ValueError, match="total_trials"):
        tune_alpha_beta(model, pilots, 1, study=where(storage="memory", total_trials=0), **FAST)


def test_a_server_that_is_down_is_explained_without_a_source_checkout_script():
    with pytest.raises(ValueError, match="Connection refused") as error:
        create_study("down", storage="postgresql+psycopg2://postgres@127.0.0.1:1/hrlpc")
    assert ".ci/postgres.sh" not in str(error.value) and "start it" in str(error.value)


# ---------------------------------------------------------------------------- the baseline, ties and noise
def scripted_episodes(landed):
    """A stand-in for evaluate_shared_control that returns episode records: episode ``j`` of every pilot lands when
    ``landed(policy, j)``, else crashes (so trials are paired, episode by episode)."""
    from sb3_hrlpc.shared_control.evaluation import EpisodeRecord, EvaluationResults

    def evaluate(policy, pilots, n_episodes, seed=0, **kwargs):
        names = list(pilots) if isinstance(pilots, dict) else [p.name for p in pilots]
        outcome = {True: "landed", False: "crashed"}
        return EvaluationResults(
            [
                EpisodeRecord(name, "shared", seed + j, outcome[bool(landed(policy, j))], 10, 0.0, 2, 8)
                for name in names
                for j in range(n_episodes)
            ]
        )

    return evaluate


def baselines(study):
    return [t.number for t in study.trials if t.user_attrs.get(BASELINE_ATTR) is True]


def test_a_new_study_flies_the_copilots_own_setting_first_and_once_even_when_runs_share_it(
    model, pilots, tmp_path, monkeypatch
):
    monkeypatch.setattr(objective_module, "evaluate_shared_control", scripted_evaluation(win=lambda p: p.alpha))
    storage = f"sqlite:///{tmp_path / 'baseline.db'}"
    own = dataclasses.replace(PRIOR, alpha=0.42, beta=0.17)
    for seed in (1, 2):  # a second run (another worker) joins the study: it finds the baseline and adds none
        study = tune_alpha_beta(model, pilots, 2, own, TRIALS, where(name="b", storage=storage, sampler_seed=seed))
    assert len(study.trials) == 4 and baselines(study) == [0]
    assert study.trials[0].params == {"alpha": 0.42, "beta": 0.17} and baseline_trial(study).number == 0
    # two workers that start together may both enqueue one: the later gives up its mark when it runs
    racing = InMemoryStorage()
    raced = create_study("raced", storage=racing)
    for _ in range(2):
        raced.enqueue_trial({"alpha": 0.42, "beta": 0.17}, user_attrs={BASELINE_ATTR: True})
    raced = tune_alpha_beta(model, pilots, 3, own, TRIALS, where(name="raced", storage=racing))
    assert [t.user_attrs.get(BASELINE_ATTR) for t in raced.trials] == [True, False, None]
    # a tuned floor is part of the copilot's own setting; a setting outside the search ranges has no baseline
    floors = dataclasses.replace(TRIALS, min_q_range=(1.0, 9.0))
    study = tune_alpha_beta(
        model, pilots, 2, dataclasses.replace(own, min_q_range=4.0), floors, where(storage="memory")
    )
    assert study.trials[0].params == {"alpha": 0.42, "beta": 0.17, "min_q_range": 4.0} and baselines(study) == [0]
    narrow = dataclasses.replace(TRIALS, alpha_range=(0.5, 1.0))
    study = tune_alpha_beta(model, pilots, 2, own, narrow, where(storage="memory"))
    assert baselines(study) == [] and baseline_trial(study) is None and compare_with_baseline(study) is None


def test_the_baseline_trial_is_never_pruned(model, pilots):
    # any score (<= 1) is below this threshold: every trial is pruned at its first report, but the baseline
    prune_all = optuna.pruners.ThresholdPruner(lower=2.0)
    study = tune_alpha_beta(model, pilots, 3, study=where(storage="memory", pruner=prune_all), **FAST)
    assert [t.state for t in study.trials] == [TrialState.COMPLETE] + [TrialState.PRUNED] * 2
    assert baselines(study) == [0]


def test_a_score_tie_goes_to_the_higher_fidelity_then_the_earlier_trial(model, pilots, monkeypatch):
    # alpha 0.2, 0.3, 0.4 land as often (0.4 by 1e-12 more: a tie within round-off); fidelity 0.73, 0.83, 0.83
    win = {0.2: 0.958, 0.3: 0.958, 0.4: 0.958 + 1e-12, 0.5: 0.5}
    fidelity = {0.2: 0.73, 0.3: 0.83, 0.4: 0.83, 0.5: 0.9}
    rates = scripted_evaluation(win=lambda p: win[p.alpha], fidelity=lambda p: fidelity[p.alpha])
    monkeypatch.setattr(objective_module, "evaluate_shared_control", rates)
    study = create_study("ties", storage="memory", pruner="none")
    for alpha in win:
        study.enqueue_trial({"alpha": alpha, "beta": 0.5})
    study.optimize(SharedControlObjective(model, pilots, **FAST), n_trials=4)
    assert study.best_trial.number == 2  # Optuna's: the highest value, fidelity unseen
    assert best_trial(study).number == 1  # tied with 0 and 2; more faithful than 0, earlier than 2
    assert best_shared_control(study, model, intent=PriorMeanDecoder()).alpha == 0.3
    frame = trials_frame(study)
    assert list(frame["best"]) == [False, True, False, False]
    assert list(frame["rank"]) == [3, 1, 2, 4]


def test_each_trial_records_its_episodes_and_a_wilson_interval_around_its_rates(model, pilots, monkeypatch):
    monkeypatch.setattr(objective_module, "evaluate_shared_control", scripted_episodes(lambda p, j: j < 3))
    trials = dataclasses.replace(TRIALS, n_episodes=5)
    study = tune_alpha_beta(model, pilots, 2, PRIOR, trials, where(storage="memory", pruner="none"))
    for trial in study.trials:
        attrs = trial.user_attrs
        assert attrs["n_episodes"] == 10 and attrs["win_rate"] == pytest.approx(0.6)
        assert 0.0 <= attrs["win_rate_ci_low"] < 0.6 < attrs["win_rate_ci_high"] <= 1.0
        assert attrs["crash_rate_ci_low"] < 0.4 < attrs["crash_rate_ci_high"]
        assert attrs["episode_scores"] == [1.0, 1.0, 1.0, -1.0, -1.0] * 2 and attrs["score_se"] > 0
    frame = trials_frame(study)
    assert "user_attrs_episode_scores" not in frame  # the CSV stays readable
    for column in ("win_rate_ci_low", "win_rate_ci_high", "crash_rate_ci_low", "score_se"):
        assert frame[column].dtype.kind == "f"
    assert list(frame["n_episodes"]) == [10, 10] and list(frame["baseline"]) == [True, False]


def test_a_best_trial_within_noise_of_the_baseline_is_flagged_and_the_copilot_keeps_its_own(model, pilots, monkeypatch):
    # the copilot's own alpha (0.5) lands episodes 0-4 of 10; any other alpha lands one more, episode 5
    one_more = scripted_episodes(lambda p, j: j < (5 if p.alpha == 0.5 else 6))
    monkeypatch.setattr(objective_module, "evaluate_shared_control", one_more)
    copilot = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=PriorMeanDecoder())
    ten = {"trials": dataclasses.replace(TRIALS, n_episodes=10), "study": where(storage="memory", pruner="none")}
    with pytest.warns(NoiseWarning, match="not distinguishable .* About \\d+ episodes per pilot") as caught:
        study, tuned = tune_copilot(copilot, pilots, 3, **ten)
    assert "instead of 10" in str(caught[0].message)
    assert (tuned.alpha, tuned.beta) == (0.5, 0.5) and best_trial(study).number != 0  # the best is not shipped
    comparison = compare_with_baseline(study)
    assert comparison.paired and comparison.difference == pytest.approx(0.2) and not comparison.distinguishable
    assert comparison.episodes_needed > 10
    # four paired episodes that all went the same way: a standard error of 0, yet too few to tell
    everything = scripted_episodes(lambda p, j: p.alpha != 0.5)
    monkeypatch.setattr(objective_module, "evaluate_shared_control", everything)
    with pytest.warns(NoiseWarning):
        own = dataclasses.replace(PRIOR, alpha=0.5, beta=0.5)
        study = tune_alpha_beta(model, pilots, 2, own, TRIALS, where(storage="memory", pruner="none"))
    assert compare_with_baseline(study).standard_error == 0.0 and compare_with_baseline(study).p_value > 0.05


def test_a_clearly_better_trial_is_shipped_without_a_noise_warning(model, pilots, monkeypatch):
    # the copilot's own alpha lands half of the episodes, any other alpha all of them
    better = scripted_episodes(lambda p, j: p.alpha != 0.5 or j < 5)
    monkeypatch.setattr(objective_module, "evaluate_shared_control", better)
    copilot = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=PriorMeanDecoder())
    ten = {"trials": dataclasses.replace(TRIALS, n_episodes=10), "study": where(storage="memory", pruner="none")}
    with warnings.catch_warnings():
        warnings.simplefilter("error", NoiseWarning)
        study, tuned = tune_copilot(copilot, pilots, 3, **ten)
    best = best_trial(study)
    assert best.number == 1 and (tuned.alpha, tuned.beta) == (best.params["alpha"], best.params["beta"])
    comparison = compare_with_baseline(study)
    assert comparison.distinguishable and comparison.difference == pytest.approx(1.0)
    assert comparison.episodes_needed is None
    # rates only (no episodes): the standard errors of the two means; scripted rates do not depend on the episodes
    monkeypatch.setattr(objective_module, "evaluate_shared_control", scripted_evaluation(win=lambda p: p.alpha))
    many = {"trials": dataclasses.replace(TRIALS, n_episodes=10**6), "study": where(storage="memory")}
    with warnings.catch_warnings():
        warnings.simplefilter("error", NoiseWarning)
        study, tuned = tune_copilot(copilot, pilots, 3, **many)
    comparison = compare_with_baseline(study)
    assert not comparison.paired and comparison.distinguishable == (comparison.difference > 0)


# ---------------------------------------------------------------------------- a real PostgreSQL server
def _postgres_worker(model_path, storage, study_name, sampler_seed):
    import torch

    torch.set_num_threads(1)
    model = MaskableQRDQN.load(model_path)
    tune_alpha_beta(
        model, make_pilots(), 1, study=where(name=study_name, storage=storage, sampler_seed=sampler_seed), **FAST
    )


def test_worker_processes_on_a_postgres_server_fill_one_study(model, postgres_url, tmp_path):
    model_path = tmp_path / "model.zip"
    model.save(model_path)
    study_name = f"workers-{uuid.uuid4().hex[:8]}"
    context = multiprocessing.get_context("spawn")
    workers = [
        context.Process(target=_postgres_worker, args=(str(model_path), postgres_url, study_name, seed))
        for seed in (1, 2)
    ]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join(timeout=120)
    try:
        assert [w.exitcode for w in workers] == [0, 0]
        study = create_study(study_name, storage=postgres_url)
        assert len(study.trials) == 2 and all(t.state == TrialState.COMPLETE for t in study.trials)
        pids = {t.user_attrs["worker"].rsplit(":", 1)[1] for t in study.trials}
        assert pids == {str(w.pid) for w in workers}  # both processes' trials are in the one study
        assert study.user_attrs["objective"]["n_episodes"] == TRIALS.n_episodes
    finally:
        for worker in workers:
            if worker.is_alive():
                worker.kill()
        optuna.delete_study(study_name=study_name, storage=make_storage(postgres_url))


def _worker_killed_mid_trial(model_path, storage, study_name, started_flag):
    """A worker whose trial never ends (its evaluation hangs) until the test kills the process."""
    import torch

    torch.set_num_threads(1)

    def hang(*args, **kwargs):
        pathlib.Path(started_flag).touch()
        while True:
            time.sleep(0.1)

    objective_module.evaluate_shared_control = hang
    model = MaskableQRDQN.load(model_path)
    tune_alpha_beta(model, make_pilots(), 1, study=where(name=study_name, storage=storage, **HEARTBEAT), **FAST)


#: a fast heartbeat, so that a killed worker's trial is stale after 2 seconds
HEARTBEAT = {"heartbeat_interval": 1, "grace_period": 2}


@pytest.mark.filterwarnings("ignore::optuna.exceptions.ExperimentalWarning")
def test_a_killed_workers_trial_becomes_fail_and_is_retried_on_postgres(model, postgres_url, tmp_path):
    model_path = tmp_path / "model.zip"
    model.save(model_path)
    storage = postgres_url.replace("postgresql://", "postgresql+psycopg2://", 1)  # the form the docs print
    study_name = f"killed-{uuid.uuid4().hex[:8]}"
    started = tmp_path / "started"
    context = multiprocessing.get_context("spawn")
    worker = context.Process(target=_worker_killed_mid_trial, args=(str(model_path), storage, study_name, str(started)))
    worker.start()
    try:
        for _ in range(1800):  # wait (up to 3 minutes) until the worker is inside its trial
            if started.exists() or not worker.is_alive():
                break
            time.sleep(0.1)
        assert started.exists(), f"the worker never started its trial (exit code {worker.exitcode})"
        worker.kill()
        worker.join(timeout=60)
        (killed,) = create_study(study_name, storage=storage, **HEARTBEAT).trials
        assert killed.state == TrialState.RUNNING  # what a dead worker leaves behind without a heartbeat
        time.sleep(HEARTBEAT["grace_period"] + 1)  # let its heartbeat go stale
        study = tune_alpha_beta(
            model, make_pilots(), 1, study=where(name=study_name, storage=storage, **HEARTBEAT), **FAST
        )
        failed, retried = study.trials
        assert failed.state == TrialState.FAIL and retried.state == TrialState.COMPLETE
        assert retried.params == killed.params
        assert RetryStaleTrialCallback.retried_trial_number(retried) == killed.number
        assert trial_counts(study) == {"complete": 1, "pruned": 0, "fail": 1, "running": 0, "waiting": 0}
        # the URL with its driver also opens in plain Optuna (as optuna-dashboard would)
        assert len(optuna.load_study(study_name=study_name, storage=storage).trials) == 2
    finally:
        if worker.is_alive():
            worker.kill()
        optuna.delete_study(study_name=study_name, storage=make_storage(storage))


def _open_storage_at_once(url, barrier):
    barrier.wait(timeout=60)
    make_storage(url)


def test_workers_opening_a_new_postgres_database_together_all_succeed(postgres_url):
    # Optuna creates its tables on first open; workers starting together on an empty database must not race.
    import sqlalchemy

    fresh = f"hrlpc_race_{uuid.uuid4().hex[:8]}"
    base = postgres_url.rsplit("/", 1)[0]
    admin_url = base.replace("postgresql://", "postgresql+psycopg2://", 1) + "/postgres"
    server = sqlalchemy.create_engine(admin_url, isolation_level="AUTOCOMMIT")
    with server.connect() as connection:
        connection.execute(sqlalchemy.text(f'CREATE DATABASE "{fresh}"'))
    url = f"{base}/{fresh}"
    context = multiprocessing.get_context("spawn")
    barrier = context.Barrier(4)
    workers = [context.Process(target=_open_storage_at_once, args=(url, barrier)) for _ in range(4)]
    try:
        for worker in workers:
            worker.start()
        for worker in workers:
            worker.join(timeout=120)
        assert [w.exitcode for w in workers] == [0, 0, 0, 0]
    finally:
        for worker in workers:
            if worker.is_alive():
                worker.kill()
        with server.connect() as connection:
            connection.execute(sqlalchemy.text(f'DROP DATABASE IF EXISTS "{fresh}" WITH (FORCE)'))
        server.dispose()
