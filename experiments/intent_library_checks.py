"""Four more ways to widen the gain-tolerant decoder's model library, measured at step 100.

``gain_tolerant_intent_decoder()`` (the default decoder's 10 pilot models, prior 0.5, plus 150 random gain variants
of the expert; eps 0.5, repeat probability rho 0.5) errs 0.12-0.26 at step 100 on the held-out designs
(``intent_gain_tolerant.md``). This script asks whether its library is too narrow in one of four ways:

1. ``delays``: every model also acting on the state ``d`` steps before (a reaction delay), each delay a further
   hypothesis of the joint posterior over (model, delay, target), with the prior split evenly over the delays;
2. ``library``: 1000 variants instead of 150, of spread 0.7, 1.0 or 1.4, and with the log likelihood tempered by
   0.5;
3. ``side engines only``: a likelihood of the human's lateral choice (left engine, right engine, neither) against
   each model's turn command, the main engine's steps left out (its timing differs most between designs); and the
   same joined to the full models as further hypotheses, with a constant probability 0.35 of the main engine so
   that both kinds of hypothesis are likelihoods of the same actions;
4. ``memory``: each pilot flies its test episodes in order and alone, and the decoder remembers the pilot
   (``remembering_pilots``, told each outcome and landing x, as the shipped copilot's decoder is).

Parts 1-3 score the library offline: the joint posterior at step 100 is the prior times the product of the step
likelihoods of steps 0..100 (the same arithmetic as ``BayesianIntentDecoder``; the first row reproduces the
package's gain-tolerant decoder on these episodes). Only episodes still running at step 100 count; the mean is over
each group's pilots. Two test sets, seeds ``--test-seeds`` + i, ``--episodes`` per pilot. Part 4 runs the package's
decoders step by step on ``--memory-episodes`` full solo episodes per pilot (``intent.py``'s seeds 100000 + i).

Writes ``intent_library_checks.{md,csv}`` under ``--out``::

    python -m experiments.intent_library_checks --episodes 8 --memory-episodes 15 --workers 2
"""

from __future__ import annotations

import argparse
import copy
import shlex
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
import torch as th

from benchmarks.pilot_groups import DECODING_GROUPS, PILOT_GROUPS
from sb3_hrlpc.common.layout import DEFAULT_TARGET_RANGE, OBS_DIM, STATE_DIM, TARGET_INDEX
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.envs import LunarLanderTarget, SharedAutonomyEnv
from sb3_hrlpc.pilots import gain_variants, pilot_population
from sb3_hrlpc.pilots.base import FIRE_LEFT, FIRE_MAIN, FIRE_RIGHT
from sb3_hrlpc.pilots.heuristic import GAIN_NAMES, HeuristicBank, heuristic_actions, heuristic_commands
from sb3_hrlpc.shared_control.evaluation import named_pilots
from sb3_hrlpc.shared_control.intent import (
    collect_pilot_rollouts,
    default_intent_decoder,
    gain_tolerant_intent_decoder,
    remembering_pilots,
)

RESULTS = Path(__file__).parent / "results"
STEP = 100
CANDIDATES = np.linspace(*DEFAULT_TARGET_RANGE, 41)
EPSILON, RHO = 0.5, 0.5  # gain_tolerant_intent_decoder's
P_MAIN = 0.35  # the side-engine hypotheses' constant probability of the main engine


def _gains(models: list) -> dict[str, np.ndarray]:
    return HeuristicBank(models).gains


def _concat(*banks: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {key: np.concatenate([bank[key] for bank in banks]) for key in GAIN_NAMES}


def _episodes(dataset) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """States ``(N, T, 8)``, the human's actions ``(N, T)``, targets and pilot names of the episodes still running
    at step 100."""
    keep = dataset.lengths > STEP
    obs = dataset.observations[keep, : STEP + 1].astype(np.float64)
    return obs[:, :, :STATE_DIM], obs[:, :, STATE_DIM:].argmax(-1), dataset.targets[keep], dataset.pilot_names[keep]


def log_likelihoods(gains, states, human, delay=0, lateral=False, chunk=20) -> np.ndarray:
    """``(M, N, G)``: each model's summed log likelihood of steps 0..100 at each candidate target."""
    n, t, _ = states.shape
    if delay:
        states = states[:, np.maximum(np.arange(t) - delay, 0)]
    full = np.empty((n, t, len(CANDIDATES), OBS_DIM))
    full[..., :STATE_DIM] = states[:, :, None, :]
    full[..., TARGET_INDEX] = CANDIDATES
    full = full.reshape(-1, OBS_DIM)
    previous = np.concatenate([np.full((n, 1), -1), human[:, :-1]], axis=1)
    repeat, first = (previous == human)[None, :, :, None], (previous < 0)[None, :, :, None]
    side = np.where(human == FIRE_LEFT, FIRE_LEFT, np.where(human == FIRE_RIGHT, FIRE_RIGHT, 0))
    out = np.empty((len(gains["threshold"]), n, len(CANDIDATES)))
    for start in range(0, len(out), chunk):
        g = {key: value[start : start + chunk] for key, value in gains.items()}
        if lateral:
            turn, _ = heuristic_commands(full, **g)
            chosen = np.where(turn > g["threshold"], FIRE_LEFT, np.where(turn < -g["threshold"], FIRE_RIGHT, 0))
            base = (1 - EPSILON) * (chosen.reshape(-1, n, t, len(CANDIDATES)) == side[None, :, :, None]) + EPSILON / 3
        else:
            actions = heuristic_actions(full, **g).reshape(-1, n, t, len(CANDIDATES))
            base = (1 - EPSILON) * (actions == human[None, :, :, None]) + EPSILON / 4
        step = np.log(np.where(first, base, RHO * repeat + (1 - RHO) * base))
        if lateral:  # the main engine's steps say nothing here
            step = np.where((human == FIRE_MAIN)[None, :, :, None], 0.0, step)
        out[start : start + chunk] = step.sum(axis=2)
    return out


def group_error(log_lik: np.ndarray, log_prior: np.ndarray, targets: np.ndarray, names: np.ndarray) -> float:
    """The posterior mean's absolute error, averaged over each pilot's episodes, then over the pilots."""
    log_post = log_lik + log_prior[:, None, None]
    post = np.exp(log_post - log_post.max(axis=(0, 2), keepdims=True)).sum(axis=0)
    errors = np.abs(post @ CANDIDATES / post.sum(axis=1) - targets)
    return float(np.mean([errors[names == name].mean() for name in dict.fromkeys(names)]))


def offline_checks(group: str, test_seed: int, n_episodes: int) -> list[dict]:
    """Parts 1-3 on one group and test set."""
    th.set_num_threads(1)
    pilots = PILOT_GROUPS[group]()
    dataset = collect_pilot_rollouts(pilots, n_episodes * len(pilots), seed=test_seed, max_steps=STEP + 1)
    states, human, targets, names = _episodes(dataset)
    population = _gains(pilot_population())
    variants = {spread: _gains(gain_variants(1000, spread, seed=0)) for spread in (0.7, 1.0, 1.4)}

    def prior(n_variants: int, copies: int = 1) -> np.ndarray:
        one = np.log(np.r_[np.full(10, 0.05), np.full(n_variants, 0.5 / n_variants)])
        return np.tile(one, copies) - np.log(copies)

    library = _concat(population, {key: value[:150] for key, value in variants[0.7].items()})
    by_delay = {d: log_likelihoods(library, states, human, delay=d) for d in (0, 1, 2, 3, 4, 6)}
    rows = {"gain-tolerant (the package's: 10 models + 150 variants, spread 0.7)": (by_delay[0], prior(150))}
    for delays in ((0, 3), (0, 2, 4, 6), (0, 1, 2, 3, 4)):
        stacked = np.concatenate([by_delay[d] for d in delays])
        rows[f"delays {', '.join(map(str, delays))} (steps)"] = (stacked, prior(150, len(delays)))
    full_population = log_likelihoods(population, states, human)
    for spread, bank in variants.items():
        wide = np.concatenate([full_population, log_likelihoods(bank, states, human)])
        rows[f"library: 10 models + 1000 variants, spread {spread:g}"] = (wide, prior(1000))
        rows[f"library: 10 models + 1000 variants, spread {spread:g}, tempered 0.5"] = (0.5 * wide, prior(1000))
    lateral = log_likelihoods(library, states, human, lateral=True)
    rows["side engines only"] = (lateral, prior(150))
    main_steps = (human == FIRE_MAIN).sum(axis=1)[None, :, None]
    as_actions = lateral + main_steps * np.log(P_MAIN) + (human.shape[1] - main_steps) * np.log(1 - P_MAIN)
    joined = np.concatenate([by_delay[0], as_actions])
    rows["full models joined with side-engine ones (prior 0.5 each)"] = (joined, prior(150, 2))
    print(group, test_seed, "scored", flush=True)
    return [
        dict(part="offline", group=group, test_seed=test_seed, decoder=name, step_100=group_error(*lp, targets, names))
        for name, lp in rows.items()
    ]


def memory_check(group: str, n_episodes: int, seed: int) -> list[dict]:
    """Part 4: each pilot flies its episodes in order, alone; the decoders decode them one step at a time."""
    th.set_num_threads(1)
    pilots = named_pilots(PILOT_GROUPS[group]())
    flights = []
    for p, (name, pilot) in enumerate(pilots):
        env = SharedAutonomyEnv(LunarLanderTarget(), pilot)
        for k in range(n_episodes):
            obs, info = env.reset(seed=seed + p + len(pilots) * k)  # intent.py's episode p + n k
            target, seen = info["target_x"], []
            while True:
                seen.append(obs.copy())
                obs, _, terminated, truncated, info = env.step(env.pilot_action)
                if terminated or truncated:
                    break
            flights.append((name, target, np.array(seen), info["outcome"], float(env.full_observation[0])))
        env.close()
    decoders = {
        "default": default_intent_decoder(),
        "default, remembering the pilot": remembering_pilots(default_intent_decoder()),
        "gain-tolerant": gain_tolerant_intent_decoder(),
        "gain-tolerant, remembering the pilot": remembering_pilots(gain_tolerant_intent_decoder()),
    }
    rows = []
    for label, decoder in decoders.items():
        per_pilot = []
        for name, _ in pilots:
            fresh = copy.deepcopy(decoder)  # a new person
            errors = []
            for _, target, observations, outcome, landing_x in (f for f in flights if f[0] == name):
                state, error = None, np.nan
                for t, o in enumerate(observations):
                    estimate, state = fresh.step(o[None], state, np.array([t == 0]))
                    if t == STEP:
                        error = abs(float(estimate[0]) - target)
                fresh.observe_outcome(state, 0, outcome, landing_x)  # a no-op unless it remembers
                errors.append(error)
            per_pilot.append(np.nanmean(errors))
        rows.append(
            dict(part="memory", group=group, test_seed=seed, decoder=label, step_100=float(np.nanmean(per_pilot)))
        )
    print(group, "memory done", flush=True)
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=8, help="test episodes per pilot and test set (parts 1-3)")
    parser.add_argument("--test-seeds", type=int, nargs="+", default=[100_000, 600_000], help="the test sets")
    parser.add_argument("--memory-episodes", type=int, default=15, help="episodes per pilot in part 4 (0: skip)")
    parser.add_argument("--memory-seed", type=int, default=100_000, help="part 4's episodes use this + i")
    parser.add_argument("--workers", type=int, default=1, help="processes")
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    command = shlex.join(
        ["python", "-m", "experiments.intent_library_checks", *(sys.argv[1:] if argv is None else argv)]
    )
    started = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        jobs = [pool.submit(offline_checks, g, s, args.episodes) for s in args.test_seeds for g in DECODING_GROUPS]
        if args.memory_episodes > 0:
            jobs += [pool.submit(memory_check, g, args.memory_episodes, args.memory_seed) for g in DECODING_GROUPS]
        frame = pd.DataFrame([row for job in jobs for row in job.result()])
    frame.to_csv(args.out / "intent_library_checks.csv", index=False)
    lines = [
        "# Four more ways to widen the gain-tolerant decoder's library: mean target error at step 100",
        "",
        f"Command: `{command}` ({time.perf_counter() - started:.0f} s, {args.workers} processes, one CPU thread each)",
        "",
        "Mean absolute target error at step 100 (observation units; the pad's half-width is 0.2), over the episodes "
        "still running, then over each group's pilots. The target is <= 0.10 on the held-out designs. See "
        "the script's docstring for each row.",
        "",
    ]
    for part, title in (("offline", "Parts 1-3: the library scored offline"), ("memory", "Part 4: the memory")):
        rows = frame[frame["part"] == part]
        if not len(rows):
            continue
        table = rows.pivot_table(index="decoder", columns=["test_seed", "group"], values="step_100", sort=False)
        table = table.reindex(columns=[(s, g) for s in rows["test_seed"].unique() for g in DECODING_GROUPS])
        table.columns = [f"{g} ({s})" for s, g in table.columns]
        episodes = f"{args.episodes} solo episodes per pilot" if part == "offline" else (
            f"{args.memory_episodes} solo episodes per pilot, flown in order")  # fmt: skip
        lines += [f"## {title} ({episodes}; columns: group (test seed))", "",
                  markdown_table(table.reset_index(), index=False, floatfmt=".3f"), ""]  # fmt: skip
    (args.out / "intent_library_checks.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
