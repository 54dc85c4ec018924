"""How precisely can *any* decoder know the target at step 100, for each held-out design? A reference per design.

The target set for the default decoder was a mean target error <= 0.10 at step 100 on pilots held out from its design.
``intent_bound.py`` showed, for the first two held-out designs, that a decoder which knows the design reaches far
below that, so their miss is one of generalisation. This script asks the same question of all five held-out
designs, including the three whose pilots have a memory (``held_out_3``'s planner is memoryless, but
``held_out_4``'s phase pilot keeps a phase and pulse counters and ``held_out_5``'s perceptual pilot acts on what it
saw 3 steps before), which a stateless pilot model cannot express.

``exact_design`` is the Bayesian decoder with the group's own control law as its pilot model, *memory included*: for
each episode it runs one copy of the design per candidate target (41 candidates over [-0.5, 0.5]), each fed the
recorded states with its candidate as the target, and scores the human's action against each copy's action::

    P(a_h | g) = (1 - eps) [a_h == pi_design(history, g)] + eps / A,   then rho [a_h == a_prev] + (1 - rho) P(...)

with the default decoder's ``eps = 0.3`` and ``rho = 0.5`` (which the mistake wrappers of each group's variants
roughly follow). It cannot be shipped: it knows the pilots it is tested on. Two estimates are reported: the
posterior mean (as every decoder of the project) and the posterior median (the estimate that minimises the
expected *absolute* error, the measure of the target). ``exact_design_noiseless`` is the same with ``eps = 0.01``
and ``rho = 0``: for the base pilot of each design, whose actions are exactly its control law, it keeps only the
targets consistent with every action so far, so its error is what the actions cannot tell apart.

``library_of_other_designs`` asks whether knowing *many* designs generalises to a new one: the default decoder's
10 pilot models plus every held-out design but the group's own (leave-one-design-out; the planner is left out of
the library for its cost), one joint posterior over (model, target) with eps 0.3 and rho 0.5.

If ``exact_design`` stays above 0.10 at step 100 on a group, no decoder that sees the states and actions of that
design's first 100 steps can meet the target there on average: the information is not yet in the data. The
default decoder's error on the same episodes is reported beside it.

Episodes are those of ``intent.py`` (``--episodes`` per pilot, seeds ``--test-seed`` + i). Writes
``intent_bound_designs.{md,csv}`` (per group) and ``intent_bound_designs.pilots.csv`` (per pilot, step 100) under
``--out``::

    python -m experiments.intent_bound_designs --episodes 15
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm import tqdm

from benchmarks.intent import REPORT_STEPS, per_pilot_curves
from benchmarks.outside_pilots import GazePilot, GlideSlopePilot, OutsideExpert, PhasePilot, PlannerPilot
from benchmarks.pilot_groups import PILOT_GROUPS
from sb3_hrlpc.common.layout import DEFAULT_TARGET_RANGE, N_ACTIONS, STATE_DIM
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.pilots import pilot_population
from sb3_hrlpc.pilots.heuristic import HeuristicBank
from sb3_hrlpc.shared_control.intent import IntentDataset, collect_pilot_rollouts, default_intent_decoder, target_errors

RESULTS = Path(__file__).parent / "results"
#: The candidate targets of every reference here (those of the default decoder).
CANDIDATES = np.linspace(*DEFAULT_TARGET_RANGE, 41)

#: Each held-out group's own design: a factory of a fresh pilot with ``reset`` and ``act`` (its memory included).
DESIGNS: dict[str, Callable[[], Any]] = {
    "held_out": OutsideExpert,
    "held_out_2": GlideSlopePilot,
    "held_out_3": PlannerPilot,
    "held_out_4": PhasePilot,
    "held_out_5": GazePilot,
}
#: The designs of the library reference (every design but the planner, whose ``act`` is about 40 times slower).
LIBRARY = ("held_out", "held_out_2", "held_out_4", "held_out_5")


def design_actions(design: Callable[[], Any], dataset: IntentDataset, horizon: int) -> np.ndarray:
    """The action each copy of ``design`` would take, one copy per candidate target, on the recorded episodes.

    For each episode, one fresh copy of the design per candidate target (:data:`CANDIDATES`) is fed the recorded
    states with its candidate as the target, step by step, so a design with a memory keeps it.

    :param design: a factory of fresh pilots of the design (``reset(seed)``, ``act(obs (9,)) -> int``)
    :param dataset: the recorded episodes (``s* = [state; one-hot(a_h)]``)
    :param horizon: the first ``horizon`` steps of each episode
    :return: ``(N, horizon, 1, G)`` actions (-1 past an episode's end)
    """
    n = len(dataset.lengths)
    actions = np.full((n, horizon, 1, len(CANDIDATES)), -1, dtype=np.int64)
    for i in tqdm(range(n), desc=getattr(design, "__name__", "design"), leave=False):
        copies = [design() for _ in CANDIDATES]
        for pilot in copies:
            pilot.reset(0)
        for t in range(min(horizon, int(dataset.lengths[i]))):
            state = dataset.observations[i, t, :STATE_DIM]
            actions[i, t, 0] = [p.act(np.r_[state, g]) for p, g in zip(copies, CANDIDATES, strict=True)]
    return actions


def population_actions(dataset: IntentDataset, horizon: int) -> np.ndarray:
    """The intended actions of the default decoder's 10 pilot models for every candidate target: ``(N, horizon,
    10, G)``."""
    bank = HeuristicBank.from_models(pilot_population())
    n, g = len(dataset.lengths), len(CANDIDATES)
    states = np.asarray(dataset.observations[:, :horizon, :STATE_DIM], dtype=np.float64)
    full = np.empty((n, horizon, g, STATE_DIM + 1))
    full[..., :STATE_DIM] = states[:, :, None, :]
    full[..., STATE_DIM] = CANDIDATES
    actions = bank.intended_actions(full.reshape(-1, STATE_DIM + 1))  # (10, n * horizon * g)
    return actions.reshape(-1, n, horizon, g).transpose(1, 2, 0, 3)


def posterior_estimates(
    predicted: np.ndarray,
    dataset: IntentDataset,
    epsilon: float = 0.3,
    repeat_probability: float = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Posterior mean and median of the target after each step, from the models' predicted actions.

    The joint posterior over (model, target) is updated with ``P(a_h | m, g) = (1 - eps) [a_h == predicted] + eps /
    A``, mixed with ``rho [a_h == a_prev]`` after the first step, as :class:`BayesianIntentDecoder` does.

    :param predicted: ``(N, T, M, G)`` each model's action for each candidate target
    :param dataset: the recorded episodes (the human's actions and the lengths)
    :param epsilon: probability ``eps`` that the human acts at random
    :param repeat_probability: probability ``rho`` that the human repeats the previous action
    :return: ``(mean, median)``, each ``(N, T)``, NaN past an episode's end
    """
    n, horizon = predicted.shape[:2]
    human = np.argmax(dataset.observations[:, :horizon, STATE_DIM:], axis=2)
    log_post = np.zeros(predicted.shape[:1] + predicted.shape[2:])
    mean, median = np.full((n, horizon), np.nan), np.full((n, horizon), np.nan)
    for t in range(horizon):
        likelihood = (1.0 - epsilon) * (predicted[:, t] == human[:, t, None, None]) + epsilon / N_ACTIONS
        if t > 0 and repeat_probability > 0:
            repeated = (human[:, t] == human[:, t - 1])[:, None, None]
            likelihood = repeat_probability * repeated + (1.0 - repeat_probability) * likelihood
        log_post += np.log(likelihood)
        posterior = np.exp(log_post - log_post.max(axis=(1, 2), keepdims=True)).sum(axis=1)
        posterior /= posterior.sum(axis=1, keepdims=True)
        mean[:, t] = posterior @ CANDIDATES
        rank = np.minimum((np.cumsum(posterior, axis=1) < 0.5).sum(axis=1), len(CANDIDATES) - 1)
        median[:, t] = CANDIDATES[rank]
    running = np.arange(horizon)[None, :] < dataset.lengths[:, None]
    return np.where(running, mean, np.nan), np.where(running, median, np.nan)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=15, help="test episodes per pilot")
    parser.add_argument("--test-seed", type=int, default=100_000, help="test episodes use test_seed + i")
    parser.add_argument("--groups", nargs="+", default=list(DESIGNS), choices=list(DESIGNS))
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    command = shlex.join(
        ["python", "-m", "experiments.intent_bound_designs", *(sys.argv[1:] if argv is None else argv)]
    )
    started = time.perf_counter()
    horizon = max(REPORT_STEPS) + 1

    rows, pilot_rows = [], []
    for group in args.groups:
        pilots = PILOT_GROUPS[group]()
        test = collect_pilot_rollouts(pilots, args.episodes * len(pilots), seed=args.test_seed, max_steps=horizon)
        own = design_actions(DESIGNS[group], test, horizon)
        mean, median = posterior_estimates(own, test)
        noiseless, _ = posterior_estimates(own, test, epsilon=0.01, repeat_probability=0.0)
        # the default decoder's family plus every *other* design (but the planner, whose act is ~40x slower)
        others = [design_actions(DESIGNS[d], test, horizon) for d in LIBRARY if d != group]
        library, _ = posterior_estimates(np.concatenate([population_actions(test, horizon), *others], axis=2), test)
        estimates = {
            "default (bayes_population)": test.targets[:, None] + target_errors(default_intent_decoder(), test),
            "exact_design (mean)": mean,
            "exact_design (median)": median,
            "exact_design_noiseless (mean)": noiseless,
            "library_of_other_designs (mean)": library,
        }
        for name, estimate in estimates.items():
            errors = np.abs(estimate - test.targets[:, None])
            curves = per_pilot_curves(errors, test.pilot_names)
            group_mean = np.nanmean(np.stack([m for m, _ in curves.values()]), axis=0)
            rows.append(dict(group=group, decoder=name, **{f"step {s}": float(group_mean[s]) for s in REPORT_STEPS}))
            for pilot, (curve, alive) in curves.items():
                pilot_rows.append(
                    dict(group=group, pilot=pilot, decoder=name, step_100=float(curve[100]), running=int(alive[100]))
                )
        print(pd.DataFrame(rows[-len(estimates) :]).to_string(index=False), flush=True)

    frame, pilot_frame = pd.DataFrame(rows), pd.DataFrame(pilot_rows)
    frame.to_csv(args.out / "intent_bound_designs.csv", index=False)
    pilot_frame.to_csv(args.out / "intent_bound_designs.pilots.csv", index=False)
    at_100 = pilot_frame.pivot_table(index=["group", "pilot"], columns="decoder", values="step_100", sort=False)
    lines = [
        "# How precisely can any decoder know the target at step 100, for each held-out design?",
        "",
        f"Command: `{command}` ({time.perf_counter() - started:.0f} s on one CPU thread)",
        "",
        "Mean absolute target error (observation units; pad half-width 0.2), averaged over the episodes still "
        f"running and then over each group's pilots, on the test episodes of `intent.py` ({args.episodes} per pilot, "
        f"seeds {args.test_seed} + i). `exact_design`: the Bayesian decoder whose pilot model is the group's own "
        "control law with its memory (one copy per candidate target), eps 0.3 and repeat probability 0.5; "
        "`exact_design_noiseless`: the same with eps 0.01 and no repeats (exact for each group's base pilot). They "
        "know the pilots they are tested on and cannot be shipped: they show what the first steps of each design "
        "carry. `library_of_other_designs`: the default decoder's 10 models plus every other held-out design but the "
        "planner (leave-one-design-out). The target is <= 0.10 at step 100.",
        "",
        markdown_table(frame, index=False, floatfmt=".3f"),
        "",
        "## Per pilot, step 100",
        "",
        markdown_table(at_100.reset_index(), index=False, floatfmt=".3f"),
        "",
    ]
    (args.out / "intent_bound_designs.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
