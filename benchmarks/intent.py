"""Intent decoders' target error over time, on the project's volunteers and on pilots held out from every design.

Two groups of pilots fly alone in ``SharedAutonomyEnv`` for N seeded episodes each:

- ``volunteers``: the 12 of ``volunteer_population()``, the project's own simulated humans (built, like the
  ``pilot_population()`` the decoders learn or assume, on ``HeuristicPilot``);
- ``held_out``: pilots of another design that no decoder was built or trained on: ``outside_expert``,
  Gymnasium's own LunarLander heuristic (``gymnasium.envs.box2d.lunar_lander.heuristic``) steered to the target by
  shifting x, and the literature's surrogates built on it: laggy (repeat the previous action w.p. 0.85, as Yoneda
  et al. 2023, and 0.8, as Reddy et al. 2018) and noisy (a uniformly random action w.p. 0.3 and 0.15);
- ``held_out_2``: a second design written fresh for this benchmark and used for nothing but evaluation:
  ``GlideSlopePilot`` (a square-root braking profile for the horizontal speed, a predictive bang-bang attitude
  loop, a descent-speed schedule and attitude-first priorities; it lands on target in 20 of 20 episodes) and its
  laggy 0.8 and noisy 0.15 / 0.3 variants.

The project's own pilots are the only ones any decoder is built, trained or tuned on; ``held_out`` and
``held_out_2`` are evaluation only. Note that Gymnasium's heuristic has the same cascaded structure as
``HeuristicPilot`` (with other gains), so ``held_out_2`` is the harder test of "another design".

Each decoder reads the recorded ``s*`` histories; its absolute target error ``|estimate - target|`` (observation
units; the target range is [-0.5, 0.5], the pad's half-width 0.2) is averaged, at each step, over the episodes
still running, then over the pilots of a group. Decoders:

- ``prior_mean``: always 0, the centre of the range (the floor);
- ``lstm``: the paper's LSTM, trained here on ``pilot_population()`` rollouts (saved to ``lstm.decoder.zip``);
- ``bayes_expert``: Bayesian inference with the default expert ``HeuristicPilot()`` as pilot model, eps 0.3;
- ``bayes_population``: ``default_intent_decoder()``, the joint Bayesian inference over (pilot of
  ``pilot_population()``, target), eps 0.3, repeat probability 0.5;
- ``trajectory``: ``TrajectoryIntentDecoder``, inference from the state trajectory only (no pilot model), its
  classifier trained here on ``pilot_population()`` and ``flawed_pilot_population()`` rollouts (saved to
  ``trajectory.decoder.zip``);
- ``trajectory+bayes``: the same fused with ``default_intent_decoder()``'s posterior (a product);
- ``qvalue_T<T>`` (with ``--model``): ``QValueIntentDecoder`` on the Q-values of a trained HRLPC member (a
  Boltzmann-rational human; no pilot model), one per ``--temperature``.

Writes ``benchmarks/results/intent.csv``, ``intent.md`` and ``intent.png`` (and ``lstm.decoder.zip``)::

    python -m benchmarks.intent --model MODEL.zip --member unconstrained --temperature 0.05 0.1 0.3

``--model shipped`` uses the copilot shipped in the package (``SharedControlPolicy.pretrained()``).

A quick check that it runs (about 3 minutes on one core; the numbers mean little)::

    python -m benchmarks.intent --train-episodes 40 --epochs 2 --episodes 2 --out /tmp/intent_check
"""

from __future__ import annotations

import argparse
import csv
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch as th

from benchmarks.outside_pilots import held_out_pilots, held_out_pilots_2
from experiments.decoders.qvalue import QValueIntentDecoder
from experiments.decoders.trajectory import train_trajectory_decoder
from sb3_hrlpc import HRLPC
from sb3_hrlpc.common.layout import PAD_HALF_WIDTH_OBS
from sb3_hrlpc.pilots import (
    HeuristicPilot,
    flawed_pilot_population,
    pilot_population,
    volunteer_population,
)
from sb3_hrlpc.shared_control.intent import (
    BayesianIntentDecoder,
    IntentDecoder,
    PriorMeanDecoder,
    collect_pilot_rollouts,
    default_intent_decoder,
    target_errors,
    train_lstm_decoder,
)

REPORT_STEPS = (0, 10, 25, 50, 100, 200)
RESULTS = Path(__file__).resolve().parent / "results"


def per_pilot_curves(errors: np.ndarray, names: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Mean error and number of running episodes at every step, for each pilot."""
    curves = {}
    for name in dict.fromkeys(names):
        rows = errors[names == name]
        alive = (~np.isnan(rows)).sum(axis=0)
        with np.errstate(invalid="ignore"):
            mean = np.where(alive > 0, np.nansum(rows, axis=0) / np.maximum(alive, 1), np.nan)
        curves[name] = (mean, alive)
    return curves


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Intent decoders' target error over time, per pilot group.")
    parser.add_argument("--train-episodes", type=int, default=600, help="pilot_population() rollouts for the LSTM")
    parser.add_argument("--epochs", type=int, default=40, help="LSTM training epochs")
    parser.add_argument("--hidden-size", type=int, default=64, help="LSTM hidden units")
    parser.add_argument("--episodes", type=int, default=40, help="episodes per pilot")
    parser.add_argument("--train-seed", type=int, default=0, help="LSTM rollouts use seeds train_seed + i")
    parser.add_argument("--test-seed", type=int, default=100_000, help="test episodes use test_seed + i")
    parser.add_argument("--trajectory-episodes", type=int, default=900, help="rollouts for the trajectory decoder")
    parser.add_argument("--trajectory-epochs", type=int, default=15, help="trajectory decoder training epochs")
    parser.add_argument(
        "--model", default=None, help="an HRLPC .zip for the qvalue decoder, or 'shipped' (the package's copilot)"
    )
    parser.add_argument("--member", default=None, help="the HRLPC member whose Q-values qvalue reads (default: best)")
    parser.add_argument(
        "--temperature", type=float, nargs="+", default=[0.1], help="qvalue's temperature(s) T, one decoder each"
    )
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    command = shlex.join(["python", "-m", "benchmarks.intent", *(sys.argv[1:] if argv is None else argv)])
    horizon = max(REPORT_STEPS) + 1
    start = time.perf_counter()

    lstm, history = train_lstm_decoder(
        pilot_population(),
        n_episodes=args.train_episodes,
        seed=args.train_seed,
        epochs=args.epochs,
        hidden_size=args.hidden_size,
        max_steps=300,
    )
    train_seconds = time.perf_counter() - start
    lstm.save(args.out / "lstm.decoder.zip")
    tic = time.perf_counter()
    trajectory, trajectory_history = train_trajectory_decoder(
        pilot_population() + flawed_pilot_population(),
        n_episodes=args.trajectory_episodes,
        seed=args.train_seed,
        epochs=args.trajectory_epochs,
        max_steps=300,
    )
    trajectory_seconds = time.perf_counter() - tic
    trajectory.save(args.out / "trajectory.decoder.zip")

    groups = {"volunteers": volunteer_population(), "held_out": held_out_pilots(), "held_out_2": held_out_pilots_2()}
    data = {
        group: collect_pilot_rollouts(
            pilots, args.episodes * len(pilots), seed=args.test_seed, max_steps=horizon, progress_bar=True,
            description=group,
        )
        for group, pilots in groups.items()
    }  # fmt: skip
    decoders: dict[str, IntentDecoder] = {
        "prior_mean": PriorMeanDecoder(),
        "lstm": lstm,
        "bayes_expert": BayesianIntentDecoder(HeuristicPilot(), epsilon=0.3),
        "bayes_population": default_intent_decoder(),
        "trajectory": trajectory,
        "trajectory+bayes": trajectory.with_action_decoder(default_intent_decoder()),
    }
    qvalue_note = "`qvalue`: not run (give `--model`)."
    if args.model is not None:
        if args.model == "shipped":
            from sb3_hrlpc import SharedControlPolicy

            model = SharedControlPolicy.pretrained().model
        else:
            model = HRLPC.load(Path(args.model), device="cpu")
        for temperature in args.temperature:
            qvalue = QValueIntentDecoder.from_model(model, member=args.member, temperature=temperature)
            decoders[f"qvalue_T{temperature:g}"] = qvalue
        member = model.members[model.member_index(args.member)].name
        qvalue_note = (
            f"`qvalue_T<T>`: `QValueIntentDecoder` (41 targets, temperature T, eps {qvalue.epsilon}) on the Q-values "
            f"of member `{member}` of `{args.model}`."
        )
    # curves[decoder][group][pilot] = (mean error per step, running episodes per step)
    curves: dict[str, dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]] = {}
    decode_seconds: dict[str, float] = {}
    for name, decoder in decoders.items():
        tic = time.perf_counter()
        curves[name] = {
            group: per_pilot_curves(target_errors(decoder, dataset), dataset.pilot_names)
            for group, dataset in data.items()
        }
        decode_seconds[name] = time.perf_counter() - tic

    with open(args.out / "intent.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["decoder", "group", "pilot", "step", "mean_abs_error", "n_episodes"])
        for name, by_group in curves.items():
            for group, by_pilot in by_group.items():
                for pilot, (mean, alive) in by_pilot.items():
                    for step in REPORT_STEPS:
                        writer.writerow([name, group, pilot, step, f"{mean[step]:.5f}", int(alive[step])])

    def average(name: str, group: str) -> np.ndarray:  # mean over a group's pilots (of those with a running episode)
        return np.nanmean(np.stack([mean for mean, _ in curves[name][group].values()]), axis=0)

    total_seconds = time.perf_counter() - start
    lines = [
        "# Intent decoders: target error over time, on the project's volunteers and on held-out pilots",
        "",
        f"Command: `{command}` ({total_seconds:.0f} s on one CPU thread, of which {train_seconds:.0f} s LSTM "
        f"rollouts and training, {trajectory_seconds:.0f} s trajectory decoder rollouts and training).",
        "",
        f"Pilots, {args.episodes} episodes each, flying alone in `SharedAutonomyEnv` (episode i of a group, flown by "
        f"its pilot i mod n, is reset with seed {args.test_seed} + i): `volunteers`, the "
        f"{len(groups['volunteers'])} of `volunteer_population()`; `held_out`, Gymnasium's LunarLander heuristic "
        "steered to the target (`outside_expert`, a design no decoder was built or trained on) and its laggy "
        "(0.85, 0.8) and noisy (0.3, 0.15) surrogates; `held_out_2`, `GlideSlopePilot`, a second design written "
        "fresh in the benchmark (square-root braking profile, predictive bang-bang attitude, descent-speed schedule) "
        "and its laggy 0.8 and noisy 0.15 / 0.3 variants. No decoder is built, trained or tuned on either held-out "
        "group. Error: |estimate - target| in observation units (target "
        f"range [-0.5, 0.5], pad half-width {PAD_HALF_WIDTH_OBS}), averaged over the episodes still running at that "
        "step, then over the group's pilots.",
        "",
        f"LSTM: hidden {args.hidden_size}, trained on {args.train_episodes} `pilot_population()` rollouts (seeds "
        f"{args.train_seed} + i, truncated to 300 steps), {args.epochs} epochs, {history.n_held_out} held out: "
        f"held-out error {history.initial_held_out_error:.3f} untrained -> {history.final_held_out_error:.3f}. "
        "Saved as `lstm.decoder.zip`.",
        "",
        f"Trajectory decoder: MLP 2 x {trajectory.hidden_size} over state features (no actions), trained on "
        f"{trajectory_history.n_episodes} rollouts of `pilot_population()` + `flawed_pilot_population()` (seeds "
        f"{args.train_seed} + i, 300 steps, {trajectory_history.n_steps} steps), {args.trajectory_epochs} epochs, "
        f"cross-entropy {trajectory_history.loss[0]:.3f} -> {trajectory_history.loss[-1]:.3f}; evidence weight "
        f"{trajectory.evidence_weight}. `trajectory+bayes`: its evidence times the posterior of "
        "`default_intent_decoder()` (action weight 1). Saved as `trajectory.decoder.zip`.",
        "",
        "Decoders: `prior_mean` (always 0), `lstm` (the paper's), `bayes_expert` (grid of 41 targets, "
        "`HeuristicPilot()` model, eps 0.3), `bayes_population` (`default_intent_decoder()`: joint posterior over "
        "the 10 pilots of `pilot_population()` x 41 targets, eps 0.3, repeat probability 0.5). " + qvalue_note,
    ]
    for group in groups:
        lines += [
            "",
            f"## Mean absolute target error, averaged over the `{group}` pilots",
            "",
            "| decoder | " + " | ".join(f"step {s}" for s in REPORT_STEPS) + " | decode time (s), all groups |",
            "|---|" + "---:|" * (len(REPORT_STEPS) + 1),
        ]
        for name in decoders:
            mean = average(name, group)
            cells = " | ".join(f"{mean[s]:.3f}" for s in REPORT_STEPS)
            lines.append(f"| {name} | {cells} | {decode_seconds[name]:.1f} |")
        alive = np.sum([a for _, a in curves["prior_mean"][group].values()], axis=0)
        lines += [
            "",
            "Running episodes: " + ", ".join(f"step {s}: {alive[s]}" for s in REPORT_STEPS) + ". The curves jump "
            "where episodes end (the set of running episodes changes).",
        ]
    lines += [
        "",
        "## Step 100: volunteers beside held-out pilots",
        "",
        "| decoder | " + " | ".join(groups) + " |",
        "|---|" + "---:|" * len(groups),
    ]
    for name in decoders:
        lines.append(f"| {name} | " + " | ".join(f"{average(name, group)[100]:.3f}" for group in groups) + " |")
    for step in (25, 100):
        lines += [
            "",
            f"## Per pilot, step {step} (mean error; running episodes)",
            "",
            "| group | pilot | " + " | ".join(decoders) + " | n |",
            "|---|---|" + "---:|" * (len(decoders) + 1),
        ]
        for group in groups:
            for pilot in curves["prior_mean"][group]:
                cells = " | ".join(f"{curves[name][group][pilot][0][step]:.3f}" for name in decoders)
                lines.append(f"| {group} | {pilot} | {cells} | {curves['prior_mean'][group][pilot][1][step]} |")
    lines += ["", "Plot: `intent.png`; all numbers: `intent.csv`.", ""]
    (args.out / "intent.md").write_text("\n".join(lines))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(groups), figsize=(6 * len(groups), 4.5), sharey=True)
    for ax, group in zip(axes, groups):
        for name in decoders:
            ax.plot(np.arange(horizon), average(name, group), label=name)
        ax.axhline(PAD_HALF_WIDTH_OBS, color="grey", linestyle=":", linewidth=1, label="pad half-width")
        ax.set_xlabel("step in episode")
        ax.set_title(f"{group}: {len(groups[group])} pilots x {args.episodes} episodes")
    axes[0].set_ylabel("|target estimate - target| (obs units)")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(args.out / "intent.png", dpi=120)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
