"""Can the copilot tell, while cautious, a skilled pilot's rare failure from a weak pilot's habit? A per-step signal.

The shipped trust (``OutcomeTrust(beta=1.0)``) turns cautious after one failed episode and never trusts again. A
forgiveness rule needs a signal of skill that the copilot sees while it is cautious, when the landings are mostly
its own doing. This script measures two per-step candidates on the test pilots, flown with the shipped copilot in
seed order (each pilot told its outcomes), over the steps of every cautious episode:

- ``would_pass``: the share of steps whose human action the *trusting* arbitration would have executed (the
  copilot's alpha, beta and Q-range floor, without its cost budget);
- ``agrees_best``: the share of steps whose human action is the member's best action.

If skilled and weak pilots score alike, no per-step rule can forgive the one and not the other. Nothing is chosen.
Writes ``trust_signal.{md,csv}`` under ``--out``::

    python -m experiments.trust_signal --episodes 20
"""

from __future__ import annotations

import argparse
import pathlib
import shlex
import sys
import time

import numpy as np
import pandas as pd
import torch as th

from benchmarks.pilot_groups import PILOT_GROUPS, pilots_of
from sb3_hrlpc import SharedControlPolicy
from sb3_hrlpc.common.layout import STATE_DIM
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.shared_control import evaluate_shared_control
from sb3_hrlpc.shared_control.policy import pretrained_copilot_path


class SignalRecorder(SharedControlPolicy):
    """The shipped copilot, unchanged, that also records both signals on its cautious rows."""

    def predict(self, observation, state=None, episode_start=None, deterministic=True):  # noqa: D102
        actions, new_state = super().predict(observation, state, episode_start, deterministic)
        info = self.last_info
        n = len(info["cautious"])
        batch = np.asarray(observation, dtype=np.float32).reshape(n, -1)
        if getattr(self, "counts", None) is None or len(self.counts) != n:
            self.counts = np.zeros((n, 3))  # steps, would_pass, agrees_best of the running episode
        if state is None:
            self.counts[:] = 0
        elif episode_start is not None:
            self.counts[np.asarray(episode_start, dtype=bool)] = 0
        cautious = info["cautious"]
        if cautious.any():
            target = np.asarray(info["target_estimate"], dtype=np.float32)[:, None]
            agent_obs = np.concatenate([batch[:, :STATE_DIM], target], axis=1)
            q_values = self.view.q_values(agent_obs)
            _, trusting = self._rule(
                q_values,
                info["human_actions"],
                self.alpha,
                self.beta,
                similarity=self.similarity,
                allowed=self.arbitration_constraint.mask(agent_obs),
                return_info=True,
                min_q_range=self.min_q_range,
            )
            self.counts[cautious, 0] += 1
            self.counts[cautious, 1] += ~trusting["overridden"][cautious]
            self.counts[cautious, 2] += (info["human_actions"] == q_values.argmax(axis=1))[cautious]
        return actions, new_state

    def observe_outcome(self, outcome: str, env: int = 0) -> bool:
        if getattr(self, "counts", None) is not None and self.counts[env, 0] > 0:
            steps, passed, agreed = self.counts[env]
            self.episodes.append(dict(pilot=self.pilot, would_pass=passed / steps, agrees_best=agreed / steps))
        return super().observe_outcome(outcome, env)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=20, help="episodes per pilot")
    parser.add_argument("--seed", type=int, default=200_000, help="episode j of every pilot uses seed + j")
    parser.add_argument("--groups", nargs="+", default=["volunteers", "surrogates"], choices=sorted(PILOT_GROUPS))
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path(__file__).parent / "results")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    command = "python -m experiments.trust_signal " + shlex.join(sys.argv[1:] if argv is None else argv)
    started = time.time()

    copilot = SignalRecorder.load(pretrained_copilot_path())
    copilot.episodes = []
    rows = []
    for pilot in pilots_of(args.groups):
        copilot.pilot, copilot.counts = pilot.name, None
        copilot.reset_pilots(1)
        result = evaluate_shared_control(copilot, [pilot], args.episodes, seed=args.seed, modes=("shared",))
        row = result.to_frame().iloc[0]
        mine = pd.DataFrame([e for e in copilot.episodes if e["pilot"] == pilot.name])
        rows.append(
            dict(
                pilot=pilot.name,
                win_rate=row["win_rate"],
                fidelity=row["fidelity"],
                cautious_episodes=len(mine),
                would_pass=mine["would_pass"].mean() if len(mine) else np.nan,
                would_pass_min=mine["would_pass"].min() if len(mine) else np.nan,
                agrees_best=mine["agrees_best"].mean() if len(mine) else np.nan,
            )
        )
        print(rows[-1], flush=True)
    frame = pd.DataFrame(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    frame.to_csv(args.out / "trust_signal.csv", index=False)
    lines = [
        "# While cautious, does a per-step signal tell skilled from weak pilots?",
        "",
        f"Command: `{command}` ({time.time() - started:.0f} s on one CPU thread)",
        "",
        f"The shipped copilot ({copilot}), {args.episodes} episodes per pilot in seed order (seeds {args.seed} + j), "
        "told each outcome. Over the steps of each cautious episode: `would_pass`, the share of human actions the "
        "trusting arbitration (alpha, beta, Q-range floor; no cost budget) would have executed; `agrees_best`, the "
        "share equal to the member's best action. Means (and the lowest `would_pass`) over the pilot's cautious "
        "episodes; NaN: never cautious. Fidelity = share of steps executing the pilot's own action.",
        "",
        markdown_table(frame, index=False, floatfmt=".2f"),
        "",
    ]
    (args.out / "trust_signal.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
