"""HRLPC's options that let loose members learn: the bandit's exploration floor, bootstrap over supported
actions, the conservative-Q term, the TD error's scale, and what each member allows."""

import numpy as np
import pytest
import torch as th
from test_hrlpc import TwoStepEnv, no_action_1_in_b  # the two-step task pays 10 for action 1 at the end

from sb3_hrlpc.constraints.base import RuleConstraint, Unconstrained
from sb3_hrlpc.hrlpc import HRLPC
from sb3_hrlpc.hrlpc.loss import member_losses
from sb3_hrlpc.hrlpc.scheduler import UCBScheduler

FAST = dict(compile_loss=False, seed=0, device="cpu", learning_starts=50, buffer_size=2000, batch_size=16)


def only_action_0(obs):
    masks = np.zeros((len(obs), 2), dtype=bool)
    masks[:, 0] = True
    return masks


def two_members(**kwargs):
    constraints = [Unconstrained(2), RuleConstraint(only_action_0, "only_0", 2)]
    params = dict(FAST, policy_kwargs=dict(net_arch=[16]))
    params.update(kwargs)
    return HRLPC("MlpPolicy", "CartPole-v1", constraints, **params)


def run_scheduler(scheduler, returns, n_episodes):
    picks = []
    for _ in range(n_episodes):
        k = scheduler.pick()
        scheduler.record(k, returns[k])
        picks.append(k)
    return np.bincount(picks, minlength=scheduler.n_members)


def test_without_a_floor_ucb_starves_a_poor_member():
    counts = run_scheduler(UCBScheduler(3, c=0.5), returns=[1.0, 0.0, 0.0], n_episodes=300)
    assert counts[1] < 0.05 * 300 and counts[2] < 0.05 * 300


@pytest.mark.parametrize("min_share", [0.3, 0.6, 1.0])
def test_exploration_floor_gives_every_member_its_share(min_share):
    counts = run_scheduler(UCBScheduler(3, c=0.5, min_share=min_share), returns=[1.0, 0.0, 0.0], n_episodes=300)
    assert np.all(counts >= np.floor(min_share * 300 / 3) - 1)
    if min_share == 1.0:
        assert counts.max() - counts.min() <= 1  # round robin


def test_exploration_floor_ignores_inactive_members():
    scheduler = UCBScheduler(3, c=0.0, min_share=1.0)
    active = [True, False, True]
    picks = [scheduler.pick(active) for _ in range(10)]
    assert 1 not in picks and abs(picks.count(0) - picks.count(2)) <= 1


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(min_explore_share=1.5), "min_explore_share"),
        (dict(bootstrap="all"), "bootstrap"),
        (dict(td_error_scale="steps"), "td_error_scale"),
        (dict(conservative_weight=-1.0), "conservative_weight"),
        (dict(elimination_margin=-1.0), "margin"),
    ],
)
def test_invalid_lever_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        two_members(**kwargs)


def test_the_elimination_margin_reaches_the_rule_and_survives_save_and_load(tmp_path):
    model = two_members(elimination_margin=1.5)
    assert model.elimination_rule.margin == 1.5 and model.elimination_margin == 1.5
    model.save(tmp_path / "m.zip")
    loaded = HRLPC.load(tmp_path / "m.zip")
    assert loaded.elimination_rule.margin == 1.5 and loaded.elimination_margin == 1.5
    assert two_members().elimination_rule.margin == 0.0  # the paper's rule by default


def test_supported_bootstrap_restricts_the_loose_member_to_actions_others_allow():
    model = two_members(bootstrap="supported")
    next_obs = th.zeros((5, 4))
    masks = model.bootstrap_masks(next_obs, np.array([0, 1])).cpu().numpy()
    assert masks[0].tolist() == [[True, False]] * 5  # unconstrained: only what only_0 allows
    assert masks[1].tolist() == [[True, False]] * 5  # the constrained member keeps its own mask
    paper = two_members(bootstrap="constraint").bootstrap_masks(next_obs, np.array([0, 1])).cpu().numpy()
    assert paper[0].tolist() == [[True, True]] * 5


def test_supported_bootstrap_targets_ignore_an_unsupported_action_however_high_its_value():
    for bootstrap, ignored in (("supported", True), ("constraint", False)):
        model = two_members(bootstrap=bootstrap)
        model.learn(200)
        with th.no_grad():  # the target net values action 1 (no other member takes it) at +1000
            head = model.quantile_net_target.head
            head.bias.view(head.bias.shape[0], -1, 2)[:, :, 1] += 1000.0  # (K, N, A)
        data = model.replay_buffer.sample(32)
        targets = model._target_quantiles(data, np.array([0, 1]))
        not_done = (data.dones.view(-1) == 0).cpu().numpy()
        top = targets[0].mean(dim=1).cpu().numpy()[not_done]
        assert (top.max() < 500) == ignored


def test_conservative_term_adds_the_cql_gap_to_each_member_loss():
    model = two_members()
    obs = th.randn(8, 4)
    actions = th.randint(0, 2, (8, 1))
    target = th.randn(2, 8, model.n_quantiles)
    plain = member_losses(model.quantile_net, obs, actions, target, None)
    with th.no_grad():
        q = model.quantile_net(obs).mean(dim=2)  # (K, B, A)
        gap = th.logsumexp(q, dim=2) - q.gather(2, actions.view(1, -1, 1).expand(2, -1, 1)).squeeze(2)
    conservative = member_losses(model.quantile_net, obs, actions, target, None, conservative_weight=0.5)
    th.testing.assert_close(conservative, plain + 0.5 * gap.mean(dim=1).sum())


def test_conservative_term_pushes_down_only_the_actions_the_batch_lacks():
    model = two_members()
    obs, actions = th.randn(16, 4), th.zeros((16, 1), dtype=th.long)  # the batch only shows action 0
    target = th.randn(2, 16, model.n_quantiles)
    grads = {}
    for weight in (0.0, 1.0):
        model.quantile_net.zero_grad()
        member_losses(model.quantile_net, obs, actions, target, None, conservative_weight=weight).backward()
        grads[weight] = model.quantile_net.head.bias.grad.view(2, -1, 2).sum(dim=1).clone()  # (K, A)
    assert th.all(grads[0.0][:, 1] == 0)  # plain QR-DQN never touches an action absent from the batch
    assert th.all(grads[1.0][:, 1] > 0)  # the conservative term lowers it (gradient descent)


def test_members_table_says_what_each_member_allows():
    model = two_members()
    model.learn(100)
    allowed = model.mean_allowed_actions()
    np.testing.assert_allclose(allowed, [2.0, 1.0])
    table = model.members_table()
    assert "allowed" in table.splitlines()[0] and "2.00" in table and "1.00" in table


def test_elimination_fires_with_the_papers_thresholds_in_a_real_run():
    """T_n = 40 and T_l = 0.0125 (the defaults), TD errors relative to the reward range: on a two-step task the
    member whose rule forbids the paying action becomes stable and is eliminated by the looser, better member."""
    model = HRLPC(
        "MlpPolicy",
        TwoStepEnv(),
        [Unconstrained(2), RuleConstraint(no_action_1_in_b, "never_pay", 2)],
        learning_rate=1e-3,
        min_explore_share=1.0,
        **dict(FAST, learning_starts=20, buffer_size=5000, batch_size=32),
        policy_kwargs=dict(net_arch=[32]),
    )
    assert (model.stable_episodes, model.stability_threshold, model.td_error_scale) == (40, 0.0125, "reward")
    model.learn(600)
    loose, tight = model.members
    assert not tight.active and loose.active
    assert "unconstrained" in tight.eliminated_reason
    stable = np.asarray(tight.td_errors[-40:])
    assert np.all(stable < 0.0125) and len(tight.td_errors) >= 40
    learning = np.asarray(loose.td_errors)[np.isfinite(loose.td_errors)]
    assert learning[:5].max() > 0.0125  # the member still learning the payoff was above T_l: T_l separates the two


@pytest.mark.slow
def test_the_loosest_member_learns_with_the_loose_member_options():
    import gymnasium as gym

    def lean_rule(obs):
        masks = np.ones((len(obs), 2), dtype=bool)
        masks[:, 0] = obs[:, 2] < 0.0  # push left only while the pole leans left
        return masks

    model = HRLPC(
        "MlpPolicy",
        "CartPole-v1",
        [Unconstrained(2), RuleConstraint(lean_rule, "lean_rule", 2)],
        learning_rate=1e-3,
        learning_starts=500,
        exploration_fraction=0.2,
        min_explore_share=0.5,
        bootstrap="supported",
        conservative_weight=1.0,
        policy_kwargs=dict(net_arch=[64, 64]),
        seed=0,
        device="cpu",
    )
    model.learn(12_000)
    loose = model.members[0]
    assert loose.n_episodes >= 0.5 * model.n_finished_episodes / 2 - 1  # the floor gave it its share
    env, returns = gym.make("CartPole-v1"), []
    for episode in range(5):
        obs, _ = env.reset(seed=episode)
        done, total = False, 0.0
        while not done:
            action, _ = model.predict(obs, deterministic=True, member="unconstrained")
            obs, reward, terminated, truncated, _ = env.step(int(action))
            total, done = total + reward, terminated or truncated
        returns.append(total)
    assert np.mean(returns) > 150.0, returns


@pytest.mark.parametrize("steps", [0, -5, 2.5])
def test_learn_refuses_a_step_count_that_is_not_positive(steps):
    with pytest.raises(ValueError, match="total_timesteps must be a positive integer"):
        two_members().learn(steps)
