"""Why a late, noisy pilot fails with the floor alone, and what the member's values are worth over all actions.

Two diagnostics behind ``arbitration_options.py`` (the reading: ``docs/results.md``, "Cheap mistakes that repeat"):

1. **The late pilot, step by step.** ``volunteer_11_late_noisy`` flies with the shipped network at alpha 0.6, beta
   0.6 and the floor m = 5 alone (the copilot shipped before the cost budget). Per episode: the outcome, the intent
   decoder's error at the last step, and in the last 60 steps how many of the pilot's actions the copilot executed
   although each cost more than 0.5 of expected return (``Q(a*) - Q(a_h)`` on the decoded target), and their sum.
2. **The member alone over all actions.** alpha = beta = 1 (the pilot is never followed unless optimal), so an
   override's action decides: ``a*`` over all four actions (``override_action="best"``) or the member's own greedy
   action over its constraint (``"member"``), with the decoded target, for every test pilot.
3. **What is left when the member flies: the target.** ``volunteer_11_late_noisy`` with the member alone
   (``override_action="member"``) over ``--member-episodes`` episodes, with the decoded target and, in the
   ``"agent"`` mode of ``evaluate_shared_control``, with the true target; per episode the decoder's error at step
   100 and at the last step, in the closed loop where the copilot flies most steps.

Writes ``late_pilot.{md,csv}`` under ``--out``.

    python -m experiments.late_pilot --episodes 20 --member-episodes 80
"""

from __future__ import annotations

import argparse
import copy
import pathlib
import shlex
import sys
import time

import numpy as np
import pandas as pd
import torch as th

from benchmarks.pilot_groups import surrogate_pilots
from benchmarks.shared_control import shipped_arbitration
from sb3_hrlpc import SharedControlPolicy
from sb3_hrlpc.common.layout import STATE_DIM
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.envs import LunarLanderTarget, SharedAutonomyEnv
from sb3_hrlpc.pilots import volunteer_population
from sb3_hrlpc.shared_control import evaluate_shared_control


def log_episode(policy: SharedControlPolicy, pilot, seed: int, costly: float = 0.5, tail: int = 60) -> dict:
    """Fly one shared episode and summarise its last ``tail`` steps."""
    env = SharedAutonomyEnv(LunarLanderTarget(), copy.deepcopy(pilot))
    obs, _ = env.reset(seed=seed)
    state, start, steps, estimates = None, np.ones(1, dtype=bool), [], []
    while True:
        actions, state = policy.predict(obs[None], state=state, episode_start=start)
        start[:] = False
        estimate = float(policy.last_info["target_estimate"][0])
        estimates.append(estimate)
        agent_obs = np.concatenate([obs[None, :STATE_DIM], [[estimate]]], axis=1).astype(np.float32)
        q = policy.view.q_values(agent_obs)[0]
        human = env.pilot_action
        steps.append((q.max() - q[human], int(actions[0]) == human))
        obs, _, terminated, truncated, info = env.step(int(actions[0]))
        if terminated or truncated:
            break
    last = np.array(steps[-tail:])
    kept_costly = last[(last[:, 1] == 1) & (last[:, 0] > costly), 0]
    return dict(
        seed=seed,
        outcome=info["outcome"],
        steps=len(steps),
        decoder_error_at_100=abs(estimates[min(100, len(estimates) - 1)] - float(env.full_observation[-1])),
        decoder_error_at_end=abs(estimate - float(env.full_observation[-1])),
        kept_costly_last60=len(kept_costly),
        kept_cost_sum_last60=float(kept_costly.sum()),
        fidelity=float(np.mean([kept for _, kept in steps])),
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=20, help="episodes per pilot (default: 20)")
    parser.add_argument(
        "--member-episodes", type=int, default=80, help="episodes of part 3, the late pilot with the member alone"
    )
    parser.add_argument("--seed", type=int, default=100_000)
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path(__file__).parent / "results")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    command = "python -m experiments.late_pilot " + shlex.join(sys.argv[1:] if argv is None else argv)
    started = time.time()

    late = next(p for p in volunteer_population() if p.name == "volunteer_11_late_noisy")
    floor_only = shipped_arbitration(alpha=0.6, beta=0.6, min_q_range=5.0, cost_memory=None)
    log = pd.DataFrame([log_episode(floor_only, late, args.seed + j) for j in range(args.episodes)])
    failed = log[log["outcome"] != "landed"]
    close = int((log["decoder_error_at_end"] <= 0.02).sum())

    pilots = volunteer_population() + surrogate_pilots()
    frames = []
    for action in ("best", "member"):
        alone = shipped_arbitration(alpha=1.0, beta=1.0, min_q_range=0.0, cost_memory=None)
        alone.override_action = action
        frame = evaluate_shared_control(alone, pilots, args.episodes, seed=args.seed, modes=("shared",)).to_frame()
        frames.append(frame.assign(override_action=action))
    member_alone = pd.concat(frames, ignore_index=True)
    columns = ["win_rate", "crash_rate", "out_of_bounds_rate", "timeout_rate", "fidelity"]
    summary = member_alone.groupby("override_action")[columns].mean()

    member = shipped_arbitration(alpha=1.0, beta=1.0, min_q_range=0.0, cost_memory=None, override_action="member")
    closed_loop = pd.DataFrame([log_episode(member, late, args.seed + j) for j in range(args.member_episodes)])
    true_target = evaluate_shared_control(member, [late], args.member_episodes, seed=args.seed, modes=("agent",))
    true_row = true_target.to_frame().iloc[0]
    by_outcome = closed_loop.groupby("outcome")[["decoder_error_at_100", "decoder_error_at_end", "fidelity"]]
    by_outcome = by_outcome.mean().assign(episodes=closed_loop["outcome"].value_counts())
    decoded_wins = int((closed_loop["outcome"] == "landed").sum())

    args.out.mkdir(parents=True, exist_ok=True)
    parts = [
        log.assign(part="late_pilot_log"),
        member_alone.assign(part="member_alone"),
        closed_loop.assign(part="member_alone_late_pilot"),
    ]
    pd.concat(parts, ignore_index=True).to_csv(args.out / "late_pilot.csv", index=False)  # one header, parts by row
    lines = [
        "# A late, noisy pilot with the floor alone, the member alone over all actions, and the target it needs",
        "",
        f"Command: `{command}` (wall time {time.time() - started:.0f} s, one CPU thread)",
        "",
        "Shipped network and decoder (`SharedControlPolicy.pretrained()`), episodes with seeds "
        f"{args.seed} + j. Fidelity = share of steps executing the pilot's own action.",
        "",
        "## 1. volunteer_11_late_noisy, alpha 0.6, beta 0.6, floor m = 5, no budget",
        "",
        f"Episodes: {len(log)}, landed {int((log['outcome'] == 'landed').sum())}. Decoder error at the last step: "
        f"median {log['decoder_error_at_end'].median():.3f}, at most 0.02 in {close} "
        f"of {len(log)} episodes. In the failed episodes' last 60 steps the copilot executed "
        f"{failed['kept_costly_last60'].min()}-{failed['kept_costly_last60'].max()} of the pilot's actions that "
        f"each cost more than 0.5 of expected return, {failed['kept_cost_sum_last60'].min():.0f}-"
        f"{failed['kept_cost_sum_last60'].max():.0f} in all.",
        "",
        markdown_table(log, index=False, floatfmt=".3f"),
        "",
        "## 2. The member alone (alpha = beta = 1) with the decoded target, 16 test pilots",
        "",
        markdown_table(summary, floatfmt=".3f"),
        "",
        "Per pilot: `late_pilot.csv` (part `member_alone`).",
        "",
        f"## 3. volunteer_11_late_noisy with the member alone: decoded against true target ({args.member_episodes} "
        "episodes)",
        "",
        f"- decoded target (the copilot's own decoder, in the closed loop): landed {decoded_wins} of "
        f"{args.member_episodes} ({decoded_wins / args.member_episodes:.3f}), crashed "
        f"{int((closed_loop['outcome'] == 'crashed').sum())}, landed off the target "
        f"{int((closed_loop['outcome'] == 'landed_off_target').sum())};",
        f"- true target (`evaluate_shared_control`'s `agent` mode, the same seeds): win rate "
        f"{true_row['win_rate']:.3f}, crash rate {true_row['crash_rate']:.3f}.",
        "",
        "Decoder error and fidelity by outcome (decoded target):",
        "",
        markdown_table(by_outcome, floatfmt=".3f"),
        "",
        "Per episode: `late_pilot.csv` (part `member_alone_late_pilot`).",
        "",
    ]
    (args.out / "late_pilot.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
