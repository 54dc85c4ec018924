"""HRLPC: the constrained multi-member algorithm (rollouts, bootstrap, ensemble, save/load, logging, errors)."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import torch._dynamo
from gymnasium import spaces
from sb3_contrib import QRDQN
from sb3_contrib.common.utils import quantile_huber_loss
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import VecNormalize

from sb3_hrlpc.constraints.base import PolicyConstraint, RuleConstraint, Unconstrained
from sb3_hrlpc.hrlpc import HRLPC
from sb3_hrlpc.hrlpc.elimination import EliminationRule
from sb3_hrlpc.hrlpc.loss import member_losses
from sb3_hrlpc.hrlpc.policies import EnsembleLinear

FAST = dict(compile_loss=False, seed=0, device="cpu")


class TwoStepEnv(gym.Env):
    """State A ([1, 0]) -> any action -> state B ([0, 1]); in B action 1 pays 10, action 0 pays 0, then the end."""

    observation_space = spaces.Box(0.0, 1.0, (2,), dtype=np.float32)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = 0
        return np.array([1.0, 0.0], dtype=np.float32), {}

    def step(self, action):
        if self.state == 0:
            self.state = 1
            return np.array([0.0, 1.0], dtype=np.float32), 0.0, False, False, {}
        reward = 10.0 if int(action) == 1 else 0.0
        return np.array([0.0, 1.0], dtype=np.float32), reward, True, False, {"is_success": reward > 0}


def no_action_1_in_b(obs):
    masks = np.ones((len(obs), 2), dtype=bool)
    masks[:, 1] = obs[:, 1] < 0.5
    return masks


def cartpole_rule(obs):
    """Push left (0) only while the pole leans left: a rule that always leaves action 1."""
    masks = np.ones((len(obs), 2), dtype=bool)
    masks[:, 0] = obs[:, 2] < 0.0
    return masks


def cartpole_constraints():
    return [Unconstrained(2), RuleConstraint(cartpole_rule, "lean_rule", 2)]


def small_model(env="CartPole-v1", constraints=None, **kwargs):
    params = dict(learning_starts=100, buffer_size=5000, batch_size=32, policy_kwargs=dict(net_arch=[32, 32]))
    params.update(FAST)
    params.update(kwargs)
    return HRLPC("MlpPolicy", env, cartpole_constraints() if constraints is None else constraints, **params)


class CheckAllowedActions(BaseCallback):
    """Asserts at every step that each env's action is allowed by its exploring member's constraint."""

    def __init__(self):
        super().__init__()
        self.checked = 0
        self.phases = set()

    def _on_step(self) -> bool:
        model = self.model
        obs, actions = model._last_obs, self.locals["actions"]
        for i, (o, a) in enumerate(zip(obs, actions, strict=True)):
            member = model.members[int(model.episodes.acting_members[i])]  # the member that took this step
            assert member.constraint.mask(o)[int(a)], f"{member.name} took disallowed action {a} in {o}"
            self.checked += 1
        if model.num_timesteps <= model.learning_starts:
            self.phases.add("warm-up")
        elif model.exploration_rate > 0.5:
            self.phases.add("exploration")
        else:
            self.phases.add("greedy")
        return True


# ------------------------------------------------------------------------------------------------- errors
def test_non_discrete_action_space_is_rejected_with_what_to_do():
    for env in ("Pendulum-v1", gym.make("Pendulum-v1")):  # a gym id and an env object
        with pytest.raises(ValueError, match="needs a Discrete action space .* got Box.*SAC or TD3"):
            HRLPC("MlpPolicy", env, [Unconstrained(1)], **FAST)


def test_observations_the_constraints_cannot_read_are_rejected_before_training():
    from sb3_hrlpc.constraints import PilotConstraint
    from sb3_hrlpc.pilots import HeuristicPilot

    pilot = PilotConstraint([HeuristicPilot()])
    # plain LunarLander: 8 values, no target's x for the pilots to read (a declared size)
    with pytest.raises(ValueError, match="reads observations of 9 values, but the env's have shape \\(8,\\).*"
                       "LunarLanderTarget"):  # fmt: skip
        HRLPC("MlpPolicy", "LunarLander-v3", [pilot, Unconstrained(4)], **FAST)

    class ReadsTheTenthValue(PolicyConstraint):  # no declared size: found by asking it for one mask
        def _batch_mask(self, observations):
            return np.broadcast_to(observations[:, 9:10] > -np.inf, (len(observations), 4)).copy()

    with pytest.raises(ValueError, match="'tenth' cannot read the env's observations of shape \\(8,\\)"):
        HRLPC("MlpPolicy", "LunarLander-v3", [ReadsTheTenthValue("tenth", 4)], **FAST)
    HRLPC("MlpPolicy", "LunarLander-v3", [Unconstrained(4)], **FAST)  # reads any observation


def test_one_constraint_not_in_a_list_is_rejected_with_the_fix():
    with pytest.raises(TypeError, match="must be a list of constraints .* pass \\[Unconstrained"):
        HRLPC("MlpPolicy", "CartPole-v1", Unconstrained(2), **FAST)


def test_zero_constraints_are_rejected():
    with pytest.raises(ValueError, match="at least one constraint"):
        HRLPC("MlpPolicy", "CartPole-v1", [], **FAST)
    with pytest.raises(ValueError, match="at least one constraint"):
        HRLPC("MlpPolicy", "CartPole-v1", **FAST)


def test_constraint_with_wrong_action_count_is_rejected():
    with pytest.raises(ValueError, match="n_actions=4"):
        HRLPC("MlpPolicy", "CartPole-v1", [Unconstrained(4)], **FAST)


def test_non_constraint_and_duplicate_names_are_rejected():
    with pytest.raises(TypeError, match="PolicyConstraint"):
        HRLPC("MlpPolicy", "CartPole-v1", [lambda obs: obs], **FAST)
    with pytest.raises(ValueError, match="unique"):
        HRLPC("MlpPolicy", "CartPole-v1", [Unconstrained(2), Unconstrained(2)], **FAST)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(stable_episodes=0), "T_n"),
        (dict(stable_episodes=-5), "T_n"),
        (dict(stability_threshold=0.0), "T_l"),
        (dict(stability_threshold=2.0), "T_l"),
        (dict(ucb_c=-0.1), "ucb_c"),
        (dict(update_members="everyone"), "update_members"),
        (dict(return_range=(5.0, -5.0)), "high > low"),
        (dict(n_quantiles=0), "n_quantiles"),
    ],
)
def test_bad_hyperparameters_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        HRLPC("MlpPolicy", "CartPole-v1", cartpole_constraints(), **FAST, **kwargs)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(batch_size=0), r"batch_size must be a whole number >= 1, got 0"),  # was a ZeroDivisionError
        (dict(batch_size=32.5), r"batch_size must be a whole number >= 1, got 32.5"),
        (dict(buffer_size=0), r"buffer_size must be a whole number >= 1"),
        (dict(learning_starts=-1), r"learning_starts must be a whole number >= 0"),
        (dict(gradient_steps=-2), r"gradient_steps must be a whole number >= -1 \(-1: as many"),
        (dict(tau=1.5), r"tau must be a number in \[0.0, 1.0\]"),
        (dict(gamma=-0.1), r"gamma must be a number in \[0.0, 1.0\]"),
        (dict(exploration_fraction=0.0), r"exploration_fraction must be a number in \(0.0, 1.0\]"),
        (dict(exploration_final_eps=2.0), r"exploration_final_eps must be a number in \[0.0, 1.0\]"),
        (dict(max_grad_norm=0.0), r"max_grad_norm must be a number in \(0.0, inf\]"),
        (dict(stats_window_size=0), r"stats_window_size must be a whole number >= 1"),
        (dict(looser_check_observations=0), r"looser_check_observations must be a whole number >= 1"),
        (dict(seed=-1), r"seed must be a whole number between 0 and 4294967295, got -1"),
    ],
)
def test_numeric_arguments_out_of_range_are_a_value_error_at_construction(kwargs, match):
    with pytest.raises(ValueError, match=match):
        HRLPC("MlpPolicy", "CartPole-v1", cartpole_constraints(), **{**FAST, **kwargs})


def test_the_users_policy_kwargs_are_left_as_given_so_they_can_be_reused_for_a_peer():
    policy_kwargs = dict(net_arch=[16])
    small_model(policy_kwargs=policy_kwargs)
    assert policy_kwargs == dict(net_arch=[16])
    QRDQN("MlpPolicy", "CartPole-v1", policy_kwargs=policy_kwargs, device="cpu")  # the same dict for the peer


def test_episode_train_freq_with_several_envs_is_rejected():
    env = make_vec_env("CartPole-v1", n_envs=2)
    with pytest.raises(ValueError, match="one env only"):
        HRLPC("MlpPolicy", env, cartpole_constraints(), **FAST)


class MemorySavingBuffer(ReplayBuffer):
    """A replay buffer that always saves memory: it keeps no next observations of its own."""

    def __init__(self, *args, **kwargs):
        kwargs.update(optimize_memory_usage=True, handle_timeout_termination=False)
        super().__init__(*args, **kwargs)


def test_a_replay_buffer_without_its_own_next_observations_is_rejected():
    # the episodes (for the TD errors) are read back from the buffer's next observations
    with pytest.raises(ValueError, match="does not support optimize_memory_usage"):
        small_model(replay_buffer_class=MemorySavingBuffer)


def test_observation_shape_mismatch_in_predict_and_q_values():
    model = small_model()
    with pytest.raises(ValueError, match="does not match the observation space"):
        model.predict(np.zeros(5))
    with pytest.raises(ValueError, match="does not match the observation space"):
        model.q_values(np.zeros((3, 2)))


def test_unknown_member_is_rejected():
    model = small_model()
    with pytest.raises(KeyError, match="No member named"):
        model.predict(np.zeros(4), member="nobody")
    with pytest.raises(IndexError, match="out of range"):
        model.q_values(np.zeros(4), member=7)


# ------------------------------------------------------------------------------------------------ rollouts
def test_masked_actions_are_never_taken_in_warm_up_exploration_and_greedy_phases():
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0)
    model = small_model(
        env,
        train_freq=(4, "step"),
        gradient_steps=1,
        learning_starts=600,
        exploration_fraction=0.5,
        exploration_final_eps=0.0,
    )
    check = CheckAllowedActions()
    model.learn(4000, callback=check)
    assert check.checked >= 4000
    assert check.phases == {"warm-up", "exploration", "greedy"}
    assert all(m.n_episodes > 0 for m in model.members)


def test_every_member_explores_and_the_running_episode_counts_as_started():
    model = small_model(learning_starts=10_000)
    model.learn(200)
    assert all(m.n_episodes >= 1 for m in model.members)
    assert model.scheduler.n_started.sum() == model.n_finished_episodes + 1  # + the running one
    assert model.scheduler.n_finished.tolist() == [m.n_episodes for m in model.members]


def test_predict_obeys_the_member_constraint_and_q_values_are_unmasked():
    model = HRLPC("MlpPolicy", TwoStepEnv(), [Unconstrained(2), RuleConstraint(no_action_1_in_b, "safe", 2)], **FAST)
    b_state = np.array([[0.0, 1.0]] * 3, dtype=np.float32)
    with th.no_grad():  # make action 1 the best of every member everywhere
        model.quantile_net.head.bias[:, :, 1::2] += 100.0
    q = model.q_values(b_state, member="safe")
    assert q.shape == (3, 2) and np.all(q[:, 1] > q[:, 0])
    actions, _ = model.predict(b_state, deterministic=True, member="safe")
    assert actions.shape == (3,) and np.all(actions == 0)
    action, _ = model.predict(b_state[0], deterministic=True, member=0)
    assert action.shape == () and int(action) == 1
    model.exploration_rate = 1.0
    random_actions, _ = model.predict(np.repeat(b_state, 50, axis=0), deterministic=False, member="safe")
    assert np.all(random_actions == 0)


def test_predict_applies_the_constraint_to_the_raw_observation_under_vec_normalize():
    seen = []

    def records_what_it_sees(obs: np.ndarray) -> np.ndarray:
        seen.append(np.array(obs))
        return np.ones((len(obs), 2), dtype=bool)

    env = VecNormalize(make_vec_env("CartPole-v1", n_envs=1, seed=0))
    rule = RuleConstraint(records_what_it_sees, "records", 2)
    model = HRLPC("MlpPolicy", env, [Unconstrained(2), rule], learning_starts=10**6, **FAST)
    model.learn(300)  # VecNormalize's running statistics move away from (0, 1)
    normalised = env.normalize_obs(np.random.default_rng(0).normal(scale=0.5, size=(16, 4)).astype(np.float32))
    seen.clear()
    model.predict(normalised, deterministic=True, member="records")  # what SB3's evaluate_policy passes
    np.testing.assert_allclose(seen[-1], env.unnormalize_obs(normalised), rtol=1e-5, atol=1e-5)
    assert not np.allclose(seen[-1], normalised)


# ---------------------------------------------------------------------------------------------- bootstrap
def test_bootstrap_max_ignores_disallowed_actions():
    constraints = [Unconstrained(2), RuleConstraint(no_action_1_in_b, "safe", 2)]
    model = HRLPC(
        "MlpPolicy",
        TwoStepEnv(),
        constraints,
        learning_rate=3e-3,
        learning_starts=100,
        gamma=0.9,
        exploration_fraction=0.3,
        policy_kwargs=dict(net_arch=[32]),
        stable_episodes=10**6,  # keep both members learning
        **FAST,
    )
    model.learn(2500)
    a_state, b_state = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    q_unc_a, q_safe_a = model.q_values(a_state, member=0)[0], model.q_values(a_state, member=1)[0]
    q_safe_b = model.q_values(b_state, member=1)[0]
    # both learned Q(B, 1) = 10 from the shared buffer, but only the unconstrained member may bootstrap on it
    assert q_safe_b[1] > 7.0
    np.testing.assert_allclose(q_unc_a, 9.0, atol=1.5)
    np.testing.assert_allclose(q_safe_a, 0.0, atol=1.5)


def test_double_q_takes_the_next_action_from_the_online_net():
    model = small_model(double_q=True)
    model.learn(300)
    data = model.replay_buffer.sample(16)
    learners = np.arange(model.n_members)
    with th.no_grad():  # make the online and target nets disagree
        model.quantile_net_target.head.bias.add_(th.randn_like(model.quantile_net_target.head.bias) * 5)
        online = model.quantile_net(data.next_observations)
        target = model.quantile_net_target(data.next_observations)
    masks = th.as_tensor(np.stack([m.constraint.mask(data.next_observations.numpy()) for m in model.members]))

    def expected(chooser):
        a = chooser.mean(dim=2).masked_fill(~masks, -np.inf).argmax(-1)
        z = target.gather(3, a[:, :, None, None].expand(-1, -1, target.shape[2], 1)).squeeze(3)
        return data.rewards.view(1, -1, 1) + 0.99 * (1 - data.dones.view(1, -1, 1)) * z

    th.testing.assert_close(model._target_quantiles(data, learners), expected(online))
    model.double_q = False
    th.testing.assert_close(model._target_quantiles(data, learners), expected(target))
    assert not th.allclose(expected(online), expected(target))


def test_n_step_returns_use_sb3_n_step_buffer():
    model = small_model(n_steps=3)
    assert isinstance(model.replay_buffer, NStepReplayBuffer)
    model.learn(400)
    data = model.replay_buffer.sample(64)
    assert data.discounts is not None and th.any(data.discounts < 0.99**2)
    assert all(m.n_episodes > 0 for m in model.members)


def test_dueling_heads_combine_value_and_centred_advantage():
    model = small_model(dueling=True)
    net = model.quantile_net
    assert net.value_head is not None and net.value_head.weight.shape[-1] == model.n_quantiles
    obs = th.randn(5, 4)
    with th.no_grad():
        z = net(obs)
        x = obs
        for layer in net.hidden:
            x = net.activation(layer(x))
        adv = net.head(x).view(2, 5, model.n_quantiles, 2)
        value = net.value_head(x).view(2, 5, model.n_quantiles, 1)
    th.testing.assert_close(z, value + adv - adv.mean(-1, keepdim=True))
    model.learn(300)


# ------------------------------------------------------------------------------------------------ ensemble
def test_ensemble_members_are_independent_linear_layers():
    layer = EnsembleLinear(3, 4, 5)
    x = th.randn(7, 4)
    out = layer(x)
    assert out.shape == (3, 7, 5)
    for k in range(3):
        th.testing.assert_close(out[k], x @ layer.weight[k] + layer.bias[k])
    out[1].sum().backward()
    assert th.all(layer.weight.grad[[0, 2]] == 0) and th.any(layer.weight.grad[1] != 0)


@pytest.mark.parametrize("dueling", [False, True])
def test_forward_of_selected_members_equals_their_rows_of_the_full_forward(dueling):
    model = small_model(
        constraints=[Unconstrained(2), *cartpole_constraints()[1:], Unconstrained(2, name="u2")], dueling=dueling
    )
    net = model.quantile_net
    obs = th.randn(6, 4)
    full = net(obs)
    for members in ([2], [0, 2], [2, 0, 1]):
        th.testing.assert_close(net(obs, th.tensor(members)), full[members])
    # acting computes only the exploring member, with the same Q-values as the full ensemble
    picks = np.array([2, 0, 2, 1, 1, 0])
    q = model.policy.member_q_values(obs.numpy(), picks)
    th.testing.assert_close(th.as_tensor(q), full.mean(dim=2)[picks, np.arange(6)])


def test_loss_is_the_sum_of_per_member_quantile_losses():
    model = small_model(constraints=[*cartpole_constraints(), Unconstrained(2, name="u2")])
    obs, actions = th.randn(16, 4), th.randint(0, 2, (16, 1))
    target = th.randn(3, 16, model.n_quantiles)
    z = model.quantile_net(obs)  # (K, B, N, A)
    current = z.gather(3, actions.view(1, 16, 1, 1).expand(3, 16, model.n_quantiles, 1)).squeeze(3)
    per_member = sum(quantile_huber_loss(current[k][:, None], target[k][:, None]) for k in range(3))
    th.testing.assert_close(member_losses(model.quantile_net, obs, actions, target, None), per_member)
    rows = th.tensor([2, 0])
    two = quantile_huber_loss(current[2][:, None], target[0][:, None]) + quantile_huber_loss(
        current[0][:, None], target[1][:, None]
    )
    th.testing.assert_close(member_losses(model.quantile_net, obs, actions, target[:2], rows), two)


def test_compiled_loss_matches_the_eager_loss_and_its_gradients():
    model = small_model(compile_loss=True)
    model.learn(300)
    data = model.replay_buffer.sample(16)
    learners = np.arange(model.n_members)
    target = model._target_quantiles(data, learners)
    grads = []
    for compiled in (True, False):
        model.compile_loss = compiled
        model.quantile_net.zero_grad()
        loss = model._online_loss(data.observations, data.actions, target, None)
        loss.backward()
        grads.append((loss.detach(), [p.grad.clone() for p in model.quantile_net.parameters()]))
    (loss_c, grad_c), (loss_e, grad_e) = grads
    th.testing.assert_close(loss_c, loss_e, rtol=1e-5, atol=1e-5)
    for gc, ge in zip(grad_c, grad_e):
        th.testing.assert_close(gc, ge, rtol=1e-4, atol=1e-5)


def test_a_new_model_of_the_same_architecture_reuses_the_compiled_loss():
    first = small_model(compile_loss=True)
    first.learn(300)
    second = small_model(compile_loss=True, seed=1)
    second.learn(150)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the eager fallback warns
        with torch._dynamo.config.patch(error_on_recompile=True):
            second.train(gradient_steps=6, batch_size=32)  # a recompilation would raise
    assert second.compile_loss  # still on the compiled path


def test_one_draw_for_many_steps_gives_the_targets_of_step_by_step_draws():
    model = small_model()
    model.learn(300)
    data = model.replay_buffer.sample(48)
    learners = np.arange(model.n_members)
    together = model._target_quantiles(data, learners)
    for part in (slice(0, 16), slice(16, 48)):
        batch = type(data)(*(None if x is None else x[part] for x in data))
        th.testing.assert_close(together[:, part], model._target_quantiles(batch, learners))


def test_eliminated_and_non_explorer_members_do_not_change():
    model = small_model()
    model.learn(300)
    before = [p.detach().clone() for p in model.quantile_net.parameters()]
    model.members[1].active = False
    model.train(gradient_steps=20, batch_size=32)
    for b, p in zip(before, model.quantile_net.parameters(), strict=True):
        assert th.equal(b[1], p[1])
        assert not th.equal(b[0], p[0])
    model.members[1].active = True
    explorer = small_model(update_members="explorer")
    explorer.learn(300)
    explorer._explorers_since_update = {1}
    before = [p.detach().clone() for p in explorer.quantile_net.parameters()]
    explorer.train(gradient_steps=20, batch_size=32)
    for b, p in zip(before, explorer.quantile_net.parameters(), strict=True):
        assert th.equal(b[0], p[0])
        assert not th.equal(b[1], p[1])


# ------------------------------------------------------------------------------------------- elimination
def test_elimination_through_the_model_is_logged_and_stops_exploration():
    constraints = [Unconstrained(2), RuleConstraint(cartpole_rule, "lean_rule", 2)]
    model = small_model(constraints=constraints, stable_episodes=10**6, verbose=1)
    model.learn(300)
    model.elimination_rule = EliminationRule(stable_episodes=3, stability_threshold=0.5)
    unc, rule = model.members
    rule.returns[:] = [-10.0] * len(rule.returns)
    unc.returns[:] = [50.0] * len(unc.returns)
    rule.td_errors[:] = [0.01] * max(3, len(rule.td_errors))
    model._check_elimination()
    assert not rule.active and unc.active
    assert "lean_rule" not in rule.eliminated_reason and "unconstrained" in rule.eliminated_reason
    assert rule.eliminated_at_episode == model.n_finished_episodes
    n_rule = rule.n_episodes
    model.learn(300, reset_num_timesteps=False)
    assert rule.n_episodes <= n_rule + 1  # never picked again (it may finish the episode it was running)
    assert model.best_member() is unc
    assert "eliminated" in model.members_table()


@pytest.mark.parametrize("td_error_scale", ["reward", "value", "return"])
def test_td_errors_are_recorded_per_explored_episode_and_scaled(td_error_scale):
    model = small_model(learning_starts=50, td_error_scale=td_error_scale)
    model.learn(1500)
    for m in model.members:
        assert len(m.td_errors) == m.n_episodes
        finite = np.asarray(m.td_errors)[np.isfinite(m.td_errors)]
        assert len(finite) > 0 and np.all(finite >= 0)
        assert len(m.raw_td_errors) == len(m.value_scales) == len(finite)
    # td error is the documented one-step formula over the episode, divided by the chosen scale
    m = model.members[0]
    steps = 5
    episode = {
        "obs": np.random.default_rng(0).normal(size=(steps, 4)).astype(np.float32),
        "next_obs": np.random.default_rng(1).normal(size=(steps, 4)).astype(np.float32),
        "actions": np.array([0, 1, 0, 1, 1]),
        "rewards": np.ones(steps, dtype=np.float32),
        "terminated": np.array([0, 0, 0, 0, 1], dtype=np.float32),
    }
    q, qn = model.q_values(episode["obs"], member=0), model.q_values(episode["next_obs"], member=0)
    q_sa = q[np.arange(steps), episode["actions"]]
    manual = np.abs(1 + 0.99 * (1 - episode["terminated"]) * qn.max(1) - q_sa)
    rewards = model.replay_buffer.rewards[: model.replay_buffer.size()]
    scale = {
        "reward": (rewards.max() - rewards.min()) or 1.0,
        "value": np.abs(q_sa).mean(),
        "return": model.scheduler.scale,
    }[td_error_scale]
    np.testing.assert_allclose(model.episode_td_error(m.index, episode), manual.mean() / scale, rtol=1e-5)
    as_bools = {**episode, "terminated": episode["terminated"].astype(bool), "rewards": np.ones(steps)}
    np.testing.assert_allclose(model.episode_td_error(m.index, as_bools), manual.mean() / scale, rtol=1e-5)


# ------------------------------------------------------------------------------------------------ save/load
def test_save_load_round_trip_keeps_predictions_bandit_and_elimination_state(tmp_path):
    model = small_model(learning_starts=50)
    model.learn(800)
    model.members[1].active = False
    model.members[1].eliminated_reason = "scripted"
    obs = np.random.default_rng(0).normal(size=(20, 4)).astype(np.float32)
    before = {k: model.predict(obs, deterministic=True, member=k)[0] for k in range(2)}
    q_before = model.q_values(obs, member=0)
    state = model.scheduler.state_dict()
    returns = [list(m.returns) for m in model.members]
    model.save(tmp_path / "hrlpc")

    loaded = HRLPC.load(tmp_path / "hrlpc", env=gym.make("CartPole-v1"), device="cpu")
    for k in range(2):
        np.testing.assert_array_equal(loaded.predict(obs, deterministic=True, member=k)[0], before[k])
    np.testing.assert_array_equal(loaded.q_values(obs, member=0), q_before)
    for key, value in state.items():
        np.testing.assert_array_equal(loaded.scheduler.state_dict()[key], value)
    assert [list(m.returns) for m in loaded.members] == returns
    assert not loaded.members[1].active and loaded.members[1].eliminated_reason == "scripted"
    assert loaded.members[1].constraint.name == "lean_rule"
    opt_a, opt_b = model.policy.optimizer.state_dict(), loaded.policy.optimizer.state_dict()
    th.testing.assert_close(opt_a["state"][0]["exp_avg"], opt_b["state"][0]["exp_avg"])

    n0, t0 = loaded.members[0].n_episodes, loaded.num_timesteps
    loaded.learn(300, reset_num_timesteps=False)
    assert loaded.num_timesteps >= t0 + 300
    assert loaded.members[0].n_episodes > n0 and loaded.members[1].n_episodes == len(returns[1])
    assert loaded.scheduler.n_finished[0] == loaded.members[0].n_episodes


class BreaksAfter(PolicyConstraint):
    """Allows everything, then raises on the ``limit``-th call (a failure in the middle of training)."""

    def __init__(self, limit: int) -> None:
        super().__init__("breaks", 2)
        self.calls, self.limit = 0, limit

    def _batch_mask(self, observations):
        self.calls += 1
        if self.calls == self.limit:
            raise RuntimeError("constraint failed")
        return np.ones((len(observations), 2), dtype=bool)


def test_failure_mid_training_leaves_the_model_saveable(tmp_path):
    model = small_model(constraints=[Unconstrained(2), BreaksAfter(400)], learning_starts=50)
    with pytest.raises(RuntimeError, match="constraint failed"):
        model.learn(5000)
    model.save(tmp_path / "broken")
    loaded = HRLPC.load(tmp_path / "broken", device="cpu")
    assert loaded.n_finished_episodes == model.n_finished_episodes
    np.testing.assert_array_equal(loaded.q_values(np.zeros(4), member=0), model.q_values(np.zeros(4), member=0))


# ------------------------------------------------------------------------------------------------- logging
def test_tensorboard_gets_per_member_and_overall_tags(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = small_model(tensorboard_log=str(tmp_path), learning_starts=50)
    model.learn(600, log_interval=1, progress_bar=True)
    runs = list(tmp_path.glob("HRLPC_*"))
    assert len(runs) == 1
    acc = EventAccumulator(str(runs[0]))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    for name in ("unconstrained", "lean_rule"):
        for what in ("mean_return", "ucb", "episodes", "td_error", "active"):
            assert f"members/{name}/{what}" in tags
    assert {"hrlpc/successes", "hrlpc/crashes", "hrlpc/feedback_given"} <= tags


def test_outcome_and_feedback_counters_follow_info():
    class Outcomes(gym.Wrapper):
        def __init__(self, env):
            super().__init__(env)
            self.episodes = 0

        def step(self, action):
            obs, r, term, trunc, info = self.env.step(action)
            if term or trunc:
                self.episodes += 1
                info = {**info, "is_success": self.episodes % 2 == 0, "outcome": "crashed"}
                info["feedback_given"] = min(self.episodes, 3)  # a running count that stops at 3
            return obs, r, term, trunc, info

    model = small_model(Outcomes(gym.make("CartPole-v1")), learning_starts=10_000)
    model.learn(500)
    n = model.n_finished_episodes
    assert n >= 5
    assert model.n_successes == n // 2 and model.n_crashes == n and model.n_feedback_given == 3


def test_best_member_prefers_higher_mean_then_looser_then_earlier():
    model = small_model(constraints=[RuleConstraint(cartpole_rule, "rule", 2), Unconstrained(2)])
    assert model.best_member().name == "unconstrained"  # no episodes: tie, the looser one
    model.members[0].returns[:] = [5.0]
    model.members[1].returns[:] = [3.0]
    assert model.best_member().name == "rule"
    model.members[1].returns[:] = [5.0]
    assert model.best_member().name == "unconstrained"
    model.members[1].active = False
    assert model.best_member().name == "rule"


def test_best_member_is_judged_by_its_recent_episodes_not_the_ones_before_it_learned():
    from sb3_hrlpc.hrlpc.members import RECENT_EPISODES, best_member

    model = small_model(constraints=[RuleConstraint(cartpole_rule, "rule", 2), Unconstrained(2)])
    model.members[0].returns[:] = [10.0] * 50  # steady
    model.members[1].returns[:] = [-100.0] * 50 + [20.0] * RECENT_EPISODES  # learned late, better now
    assert model.members[1].mean_return < model.members[0].mean_return
    assert model.best_member().name == "unconstrained"
    assert best_member(model.members, window=None).name == "rule"  # the whole-history mean still says otherwise
    with pytest.raises(ValueError, match="window"):
        best_member(model.members, window=0)


@pytest.mark.slow
def test_hrlpc_improves_its_return_on_cartpole():
    model = HRLPC(
        "MlpPolicy",
        "CartPole-v1",
        cartpole_constraints(),
        learning_rate=1e-3,
        learning_starts=500,
        exploration_fraction=0.2,
        policy_kwargs=dict(net_arch=[64, 64]),
        seed=0,
        device="cpu",
    )
    model.learn(12_000)
    first = np.mean([m.returns[0] for m in model.members])  # random-action episodes
    eval_env = gym.make("CartPole-v1")
    eval_env.reset(seed=0)  # seeded evaluation episodes
    mean_reward, _ = evaluate_policy(model, eval_env, n_eval_episodes=5, deterministic=True)
    # A random policy balances ~20 steps; this run reaches 155-162 on six evaluation seeds, and its training is not
    # bit-identical across torch thread counts, so the bar leaves room below that while still demanding learning.
    assert mean_reward > max(100.0, 4 * first)
    assert sum(m.n_episodes for m in model.members) == model.n_finished_episodes


# ---------------------------------------------------------------------------- defects a peer's suite found
def test_predict_runs_the_networks_in_eval_mode_after_learning():
    model = small_model()
    model.learn(200)
    model.predict(np.zeros(4, dtype=np.float32), deterministic=True)
    assert not model.policy.training
    assert not any(m.training for m in model.policy.quantile_net.modules())


class BatchNormExtractor(BaseFeaturesExtractor):
    """Features through BatchNorm, whose running statistics are buffers, not parameters."""

    def __init__(self, observation_space: spaces.Box) -> None:
        super().__init__(observation_space, features_dim=observation_space.shape[0])
        self.norm = th.nn.BatchNorm1d(observation_space.shape[0])

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.norm(observations)


def test_target_networks_get_the_batch_norm_running_statistics():
    policy_kwargs = dict(net_arch=[16], features_extractor_class=BatchNormExtractor)
    model = small_model(policy_kwargs=policy_kwargs, target_update_interval=1)
    model.learn(300)
    online = model.quantile_net.features_extractor.norm
    target = model.quantile_net_target.features_extractor.norm
    assert not th.allclose(online.running_mean, th.zeros_like(online.running_mean))  # training moved them
    # the target net runs in eval mode (its own statistics never move): they are copies of the online ones
    assert not th.allclose(target.running_mean, th.zeros_like(target.running_mean))
    assert not th.allclose(target.running_var, th.ones_like(target.running_var))


def test_an_episodes_td_error_does_not_move_the_batch_norm_statistics():
    policy_kwargs = dict(net_arch=[16], features_extractor_class=BatchNormExtractor)
    model = small_model(policy_kwargs=policy_kwargs)
    model.learn(300)
    model.train(gradient_steps=1, batch_size=32)  # leaves the networks in training mode
    norm = model.quantile_net.features_extractor.norm
    before = norm.running_mean.clone()
    obs = np.random.default_rng(0).normal(size=(5, 4)).astype(np.float32) + 3.0
    episode = dict(obs=obs, next_obs=obs, actions=np.ones(5, np.int64), rewards=np.ones(5, np.float32))
    model.episode_td_error(0, {**episode, "terminated": np.zeros(5, np.float32)})
    th.testing.assert_close(norm.running_mean, before)


def test_named_learner_settings_are_fresh_hrlpc_keyword_arguments():
    from sb3_hrlpc.hrlpc.learner_settings import learner_settings

    tuned, paper = learner_settings("tuned"), learner_settings("paper")
    assert paper["learning_rate"] == 1e-4 and paper["target_update_interval"] == 4
    assert callable(tuned["learning_rate"]) and tuned["learning_rate"](1.0) > tuned["learning_rate"](0.5) > 0
    tuned["policy_kwargs"]["net_arch"].append(7)  # a copy: the next caller is not affected
    assert learner_settings("tuned")["policy_kwargs"]["net_arch"] == [128, 128]
    model = small_model(**{k: v for k, v in learner_settings("tuned").items() if k != "policy_kwargs"})
    assert model.gamma == 0.995 and model.batch_size == 64
    with pytest.raises(ValueError, match="paper"):
        learner_settings("zoo")
