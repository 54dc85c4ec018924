import gymnasium as gym
import numpy as np

from sb3_hrlpc import HRLPC
from sb3_hrlpc.constraints import RuleConstraint, Unconstrained


def test_verbose_training_with_long_member_names_prints_without_key_collisions(capsys):
    # SB3's stdout logger truncates keys to 36 characters; per-member tags must not collide there
    long = "a_constraint_with_a_rather_long_descriptive_name"
    constraints = [Unconstrained(2)] + [
        RuleConstraint(lambda o: np.ones((len(o), 2), dtype=bool), f"{long}_{i}", n_actions=2) for i in range(2)
    ]
    model = HRLPC(
        "MlpPolicy",
        gym.make("CartPole-v1"),
        constraints=constraints,
        learning_starts=50,
        policy_kwargs={"net_arch": [16]},
        n_quantiles=5,
        verbose=1,
        compile_loss=False,
        seed=0,
    )
    model.learn(300, log_interval=1)
    printed = capsys.readouterr().out
    assert "hrlpc/" in printed and "successes" in printed
    assert long not in printed  # per-member scalars go to TensorBoard, not to the console table
