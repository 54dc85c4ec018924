"""UCBSchedulerCallback: the bandit runs as an SB3 callback in every learn call, and each episode (its last
transition included) stays with the member that explored it."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, StopTrainingOnMaxEpisodes
from stable_baselines3.common.env_util import make_vec_env

from sb3_hrlpc.constraints.base import RuleConstraint
from sb3_hrlpc.hrlpc import HRLPC, UCBSchedulerCallback
from sb3_hrlpc.hrlpc.episodes import EpisodeTracker

FAST = dict(
    compile_loss=False, seed=0, device="cpu", buffer_size=5000, batch_size=32, policy_kwargs=dict(net_arch=[16])
)


def only(action: int):
    def rule(obs: np.ndarray) -> np.ndarray:
        masks = np.zeros((len(obs), 2), dtype=bool)
        masks[:, action] = True
        return masks

    return rule


def left_or_right():
    """Two members that can never take the same action: any mis-attributed step shows."""
    return [RuleConstraint(only(0), "always_left", 2), RuleConstraint(only(1), "always_right", 2)]


class SeesThePick(BaseCallback):
    """A user callback: records the scheduler callback in front of it and what it sees at episode ends."""

    def __init__(self):
        super().__init__()
        self.first_callbacks = []
        self.ends = []

    def _on_step(self) -> bool:
        self.first_callbacks.append(type(self.locals["callback"].callbacks[0]))
        for i in np.flatnonzero(self.locals["dones"]):
            model = self.model
            episodes = model.episodes
            self.ends.append((int(episodes.acting_members[i]), int(episodes.members[i]), model.n_finished_episodes))
        return True


@pytest.mark.parametrize("wrap", [lambda cb: cb, lambda cb: [cb], lambda cb: CallbackList([cb])])
def test_scheduler_callback_runs_in_front_of_the_user_callbacks(wrap):
    model = HRLPC("MlpPolicy", "CartPole-v1", left_or_right(), learning_starts=50, **FAST)
    user = SeesThePick()
    model.learn(300, callback=wrap(user))
    assert set(user.first_callbacks) == {UCBSchedulerCallback}
    assert len(user.ends) == model.n_finished_episodes > 4
    # at an episode end the user callback already sees the episode counted and the next member picked
    assert [finished for _, _, finished in user.ends] == list(range(1, len(user.ends) + 1))
    # ... and the member picked at one episode end is the one that acts in the next episode
    assert [picked for _, picked, _ in user.ends[:-1]] == [acted for acted, _, _ in user.ends[1:]]
    # with two members UCB alternates at first: the next pick differs from the member that just explored
    acted, picked, _ = user.ends[0]
    assert (acted, picked) == (0, 1)


class RecordingTracker(EpisodeTracker):
    """An episode tracker that also keeps ``(member, actions)`` of every episode it hands out."""

    def __init__(self):
        super().__init__()
        self.handed_out = []

    def pop_finished(self):
        finished = super().pop_finished()
        self.handed_out += [(ep.member, set() if ep.steps is None else set(ep.steps["actions"])) for ep in finished]
        return finished


def record_closed_episodes(model):
    """Give the model a tracker that records ``(member, actions)`` of every episode closed for its TD error."""
    model.episodes = RecordingTracker()
    return model.episodes.handed_out


def test_every_stored_episode_stays_with_the_member_that_explored_it():
    model = HRLPC("MlpPolicy", "CartPole-v1", left_or_right(), learning_starts=10**6, **FAST)  # warm-up only
    queued = record_closed_episodes(model)
    model.learn(400)
    assert len(queued) == model.n_finished_episodes > 4
    for k, actions in queued:
        assert actions == {k}, f"an episode explored by member {k} holds actions {actions}"  # last step included
    for m in model.members:
        assert len(m.returns) == len(m.td_errors) == model.scheduler.n_finished[m.index]


def test_episode_returns_are_credited_per_env_with_several_envs():
    env = make_vec_env("CartPole-v1", n_envs=3, seed=0)
    model = HRLPC("MlpPolicy", env, left_or_right(), learning_starts=10**6, train_freq=1, **FAST)
    model.learn(600)
    returns = sorted(r for m in model.members for r in m.returns)
    monitor = sorted(float(info["r"]) for info in model.ep_info_buffer)  # SB3's Monitor, same episodes
    assert len(returns) == model.n_finished_episodes == len(monitor)
    np.testing.assert_allclose(returns, monitor)


def test_functional_callbacks_still_work():
    model = HRLPC("MlpPolicy", "CartPole-v1", left_or_right(), learning_starts=50, **FAST)
    calls = []
    model.learn(120, callback=lambda local_vars, global_vars: calls.append(1) or True)
    assert len(calls) == model.num_timesteps >= 120  # one call per env step


class NamesTheExplorer(BaseCallback):
    """A user callback that reads who flew each finished episode from its info."""

    def __init__(self):
        super().__init__()
        self.explorers = []

    def _on_step(self) -> bool:
        for i in np.flatnonzero(self.locals["dones"]):
            info = self.locals["infos"][i]
            self.explorers.append((info[UCBSchedulerCallback.INFO_KEY], float(info["episode"]["r"])))
        return True


def test_a_finished_episodes_info_names_the_member_that_explored_it_not_the_next_pick():
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0)
    model = HRLPC("MlpPolicy", env, left_or_right(), learning_starts=10**6, train_freq=1, **FAST)
    user = NamesTheExplorer()
    model.learn(400, callback=user)
    assert len(user.explorers) == model.n_finished_episodes > 4
    for m in model.members:  # the returns the info credits to each name are exactly that member's returns
        named = [r for name, r in user.explorers if name == m.name]
        np.testing.assert_allclose(named, m.returns)


def test_stopping_at_an_episode_end_keeps_every_episode_with_its_own_member_across_learn_calls():
    # StopTrainingOnMaxEpisodes stops at an episode's last step, which SB3 then never stores
    model = HRLPC("MlpPolicy", "CartPole-v1", left_or_right(), learning_starts=10**6, **FAST)  # warm-up only
    queued = record_closed_episodes(model)
    model.learn(10**5, callback=StopTrainingOnMaxEpisodes(max_episodes=3))
    assert model.n_finished_episodes == 3 and len(queued) == 3
    model.learn(10**5, callback=StopTrainingOnMaxEpisodes(max_episodes=3), reset_num_timesteps=False)
    assert model.n_finished_episodes == 6 and len(queued) == 6
    for k, actions in queued:
        assert actions == {k}  # no episode holds another member's steps
    for m in model.members:  # every credited return has its TD error entry
        assert len(m.returns) == len(m.td_errors) == model.scheduler.n_finished[m.index]


class StopsAfter(CallbackList):
    """A user's CallbackList that stops training itself after ``n`` steps."""

    def __init__(self, n: int):
        super().__init__([SeesThePick()])
        self.n = n

    def _on_step(self) -> bool:
        super()._on_step()
        return self.n_calls < self.n


def test_a_callback_list_runs_as_one_callback_and_can_stop_training():
    model = HRLPC("MlpPolicy", "CartPole-v1", left_or_right(), learning_starts=10**6, **FAST)
    stops = StopsAfter(100)
    model.learn(2000, callback=stops)
    assert stops.n_calls == 100
    assert model.num_timesteps == 100  # as sb3_contrib.QRDQN stops


class FailsAtEpisodeEnd(BaseCallback):
    """Raises (as Ctrl-C would) at the last step of the ``n``-th episode, before SB3 stores that step."""

    def __init__(self, n: int):
        super().__init__()
        self.n, self.ends = n, 0

    def _on_step(self) -> bool:
        self.ends += int(self.locals["dones"].sum())
        if self.ends >= self.n:
            raise KeyboardInterrupt
        return True


def test_a_failure_at_an_episode_end_leaves_one_td_error_per_episode_saved_and_when_learning_goes_on(tmp_path):
    model = HRLPC("MlpPolicy", "CartPole-v1", left_or_right(), learning_starts=10**6, **FAST)  # warm-up only
    queued = record_closed_episodes(model)
    with pytest.raises(KeyboardInterrupt):
        model.learn(10**5, callback=FailsAtEpisodeEnd(3))
    assert model.n_finished_episodes == 3
    model.save(tmp_path / "model")  # the cut-off episode is closed, queued for its TD error and saved so
    model.learn(300, reset_num_timesteps=False)
    for k, actions in queued:
        assert actions == {k}  # the cut-off episode's steps were not merged into the next member's episode
    for m in model.members:
        assert len(m.returns) == len(m.td_errors) == model.scheduler.n_finished[m.index]
    loaded = HRLPC.load(tmp_path / "model.zip", env=gym.make("CartPole-v1"))
    loaded.learn(300, reset_num_timesteps=False)
    for m in loaded.members:
        assert len(m.returns) == len(m.td_errors) == loaded.scheduler.n_finished[m.index]
