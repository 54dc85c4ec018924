"""UCBScheduler: every member tried once first, then argmax of mu_k + c sqrt(log t) / sqrt(n_k)."""

import numpy as np
import pytest

from sb3_hrlpc.hrlpc.scheduler import UCBScheduler


def run_episode(s: UCBScheduler, returns: dict[int, float], active=None) -> int:
    k = s.pick(active)
    s.record(k, returns[k])
    return k


def test_each_active_member_is_tried_once_in_order_first():
    s = UCBScheduler(4, c=1.0)
    # member 0 has a great return, yet 1, 2, 3 are tried before it is picked again
    picks = [run_episode(s, {0: 100.0, 1: -5.0, 2: -7.0, 3: -9.0}) for _ in range(4)]
    assert picks == [0, 1, 2, 3]


def test_picks_follow_the_ucb_rule_on_scripted_returns():
    c = 0.7
    s = UCBScheduler(3, c=c)
    scripted = {0: 10.0, 1: 0.0, 2: 5.0}
    for _ in range(3):
        run_episode(s, scripted)
    history = {k: [v] for k, v in scripted.items()}
    for _ in range(30):
        # expected pick, computed by hand from the documented formula and running min/max normalisation
        all_returns = [r for rs in history.values() for r in rs]
        low, high = min(all_returns), max(all_returns)
        t = sum(len(v) for v in history.values())
        ucb = [
            (np.mean(history[k]) - low) / (high - low) + c * np.sqrt(np.log(t)) / np.sqrt(len(history[k]))
            for k in range(3)
        ]
        expected = int(np.argmax(ucb))
        k = s.select()
        assert k == expected
        np.testing.assert_allclose(s.ucb_values(), ucb)
        s.start(k)
        s.record(k, scripted[k])
        history[k].append(scripted[k])
    counts = s.n_finished
    assert counts[0] > counts[2] > counts[1]  # the best member explores most, all keep being tried


def test_c_zero_is_greedy_and_large_c_spreads_the_episodes():
    greedy, curious = UCBScheduler(3, c=0.0), UCBScheduler(3, c=10.0)
    for s in (greedy, curious):
        for _ in range(60):
            run_episode(s, {0: 1.0, 1: 3.0, 2: 2.0})
    assert greedy.n_finished.tolist() == [1, 58, 1]
    assert curious.n_finished.min() >= 15


def test_inactive_members_are_never_picked():
    s = UCBScheduler(3, c=1.0)
    active = np.array([True, False, True])
    picks = [run_episode(s, {0: 0.0, 1: 100.0, 2: 1.0}, active) for _ in range(20)]
    assert 1 not in picks
    assert np.isnan(s.ucb_values(active)[1])


def test_fixed_return_range_normalises_means():
    s = UCBScheduler(2, c=0.0, return_range=(-100.0, 100.0))
    s.pick()
    s.record(0, 50.0)
    np.testing.assert_allclose(s.normalised_means()[0], 0.75)
    assert s.scale == 200.0
    running = UCBScheduler(2, c=0.0)
    for k, r in ((0, 50.0), (1, -50.0)):
        running.start(k)
        running.record(k, r)
    np.testing.assert_allclose(running.normalised_means(), [1.0, 0.0])
    assert running.scale == 100.0


def test_running_episodes_count_as_tries_with_several_envs():
    s = UCBScheduler(2, c=1.0)
    # three envs start episodes before any finishes: both members are tried, then the third env picks by UCB
    picks = [s.pick() for _ in range(3)]
    assert picks[:2] == [0, 1]
    assert s.total_started == 3
    s.abandon(picks[2])  # that env was reset: its episode never finishes
    assert s.total_started == 2
    s.record(0, 1.0)
    s.record(1, 2.0)
    with pytest.raises(ValueError, match="no running episode"):
        s.abandon(0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(n_members=0), "at least one member"),
        (dict(n_members=2, c=-1.0), "must be >= 0"),
        (dict(n_members=2, return_range=(1.0, 1.0)), "high > low"),
    ],
)
def test_invalid_scheduler_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        UCBScheduler(**kwargs)
