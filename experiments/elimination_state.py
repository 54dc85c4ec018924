"""Where HRLPC's elimination stands at the end of a run, member by member, from ``beyond_pilots.py``'s histories.

For every member of ``graded_constraint_family(flawed_pilot_population())``: its episodes, mean return ``mu_k``,
the share of its last ``T_n`` per-episode TD errors below ``T_l``, whether it is *stable* (condition (a): all of
them below), which active members are strictly looser with a higher mean return (condition (b)), and so whether
the paper's rule eliminates it now. It also reads ``T_l`` against the TD errors: the share of *all* episodes below
``T_l``, per member. The rule is :class:`sb3_hrlpc.hrlpc.elimination.EliminationRule` itself; the looser-than
relation is the family's declared one, or checked on states the flawed pilots visit where none is declared.

Reads ``<name>.histories.csv`` (or a ``.partial.json`` of a run still going) and ``<name>.members.csv`` if present
(eliminations that fired); writes ``<name>.elimination.md``. For each elimination that fired it also weighs the
evidence behind condition (b): the difference of the two mean returns in standard errors, ``z``.

    python -m experiments.elimination_state benchmarks/results/bp300_s0.histories.csv
"""

from __future__ import annotations

import argparse
import json
import pathlib
import re

import gymnasium as gym
import numpy as np
import pandas as pd

import sb3_hrlpc  # noqa: F401  (registers the env)
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.constraints import graded_constraint_family
from sb3_hrlpc.hrlpc.elimination import EliminationRule
from sb3_hrlpc.pilots import flawed_pilot_population


def visited_states(n_episodes: int = 5, seed: int = 0) -> np.ndarray:
    """States the flawed pilots' intended policies visit: where the looser-than relation is checked."""
    env = gym.make("sb3_hrlpc/LunarLanderTarget-v0")
    states = []
    for i, pilot in enumerate(flawed_pilot_population()):
        for j in range(n_episodes):
            obs, _ = env.reset(seed=seed + 100 * i + j)
            done = False
            while not done:
                states.append(obs)
                obs, _, terminated, truncated, _ = env.step(int(pilot.intended_action(obs)))
                done = terminated or truncated
    env.close()
    return np.asarray(states, dtype=np.float32)


def read_histories(path: pathlib.Path) -> pd.DataFrame:
    if path.suffix == ".json":
        return pd.DataFrame(json.loads(path.read_text())["histories"])
    return pd.read_csv(path)


def state_table(histories: pd.DataFrame, rule: EliminationRule, active: dict[str, bool]) -> pd.DataFrame:
    """One row per member: the two conditions of the rule at the end of the history."""
    constraints = {c.name: c for c in graded_constraint_family(flawed_pilot_population())}
    names = [n for n in constraints if n in set(histories["member"])]
    td = {n: histories.loc[histories["member"] == n, "td_error"].astype(float).tolist() for n in names}
    returns = {n: histories.loc[histories["member"] == n, "episode_return"].astype(float) for n in names}
    mu = {n: float(r.mean()) for n, r in returns.items()}
    se = {n: float(r.std(ddof=1) / np.sqrt(len(r))) if len(r) > 1 else float("nan") for n, r in returns.items()}
    observations = visited_states()
    rows = []
    for name in names:
        last = np.asarray(td[name][-rule.stable_episodes :])
        beaten_by = [
            other
            for other in names
            if other != name
            and active.get(other, True)
            and mu[other] - mu[name] > (rule.margin * np.hypot(se[other], se[name]) if rule.margin else 0.0)
            and constraints[other].is_looser_than(constraints[name], observations=observations)
        ]
        stable = rule.is_stable(td[name])
        all_td = np.asarray(td[name])
        rows.append(
            dict(
                member=name,
                episodes=len(td[name]),
                mean_return=mu[name],
                td_median_last=float(np.nanmedian(last)) if len(last) else float("nan"),
                td_max_last=float(np.nanmax(last)) if len(last) else float("nan"),
                share_last_below_T_l=float(np.mean(last < rule.stability_threshold)) if len(last) else float("nan"),
                share_all_below_T_l=float(np.mean(all_td < rule.stability_threshold)) if len(all_td) else float("nan"),
                stable=stable,
                looser_and_better=", ".join(beaten_by) or "-",
                eliminated_now=bool(stable and beaten_by and active.get(name, True)),
                active=active.get(name, True),
            )
        )
    return pd.DataFrame(rows)


def evidence_table(histories: pd.DataFrame, fired: pd.DataFrame, total_steps: float) -> pd.DataFrame:
    """For each elimination that fired: ``z = (mu_j - mu_k) / sqrt(se_j^2 + se_k^2)``, the difference of the mean
    returns the rule compared (from the recorded reason) in standard errors of the two means.

    The eliminated member ``k`` flew no episode after its elimination, so its standard error is exact. The
    histories do not record when the eliminator ``j`` flew each episode, so ``se_j`` is approximate: the standard
    deviation of all of ``j``'s returns over the square root of its episodes up to then, taken as its final count
    times the share of the run's steps elapsed.
    """
    rows = []
    for _, row in fired.iterrows():
        match = re.search(r"'(.+)' is strictly looser .*\((-?[\d.]+) > (-?[\d.]+)\)", str(row["eliminated_reason"]))
        if match is None:
            continue
        by, mu_j, mu_k = match.group(1), float(match.group(2)), float(match.group(3))
        returns_k = histories.loc[histories["member"] == row["member"], "episode_return"].astype(float)
        returns_j = histories.loc[histories["member"] == by, "episode_return"].astype(float)
        n_j = max(2.0, len(returns_j) * float(row["eliminated_at_timestep"]) / total_steps)
        se_k = returns_k.std(ddof=1) / np.sqrt(len(returns_k))
        se_j = returns_j.std(ddof=1) / np.sqrt(n_j)
        rows.append(
            dict(
                eliminated=row["member"],
                by=by,
                at_step=int(row["eliminated_at_timestep"]),
                mu_by=mu_j,
                mu_eliminated=mu_k,
                se_by_approx=se_j,
                se_eliminated=se_k,
                z=(mu_j - mu_k) / np.sqrt(se_j**2 + se_k**2),
            )
        )
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("histories", type=pathlib.Path, nargs="+", help="histories.csv or partial.json files")
    parser.add_argument("--stable-episodes", type=int, default=40, help="T_n (default: the paper's 40)")
    parser.add_argument("--stability-threshold", type=float, default=0.0125, help="T_l (default: the paper's)")
    parser.add_argument("--total-steps", type=float, default=300_000, help="the run's env steps (for se_j)")
    parser.add_argument("--margin", type=float, default=0.0, help="the run's elimination margin z (default: 0)")
    args = parser.parse_args(argv)
    rule = EliminationRule(args.stable_episodes, args.stability_threshold, args.margin)
    for path in args.histories:
        histories = read_histories(path)
        members_file = path.with_name(path.name.replace(".histories.csv", ".members.csv"))
        members = pd.DataFrame()
        if members_file.exists() and members_file != path:
            members = pd.read_csv(members_file)
        # a run of several populations (beyond_pilots --population ...) has one set of members per population
        keys = ["population", "seed"] if "population" in histories.columns else ["seed"]
        for key, group in histories.groupby(keys):
            population, seed = key if len(keys) == 2 else ("", key[0] if isinstance(key, tuple) else key)
            run_members = members
            if population and "population" in members.columns:
                run_members = members[members["population"] == population]
            active: dict[str, bool] = {}
            fired = pd.DataFrame()
            if not run_members.empty:
                active = dict(zip(run_members["member"], run_members["active"].astype(bool)))
                fired = run_members[~run_members["active"].astype(bool)]
            table = state_table(group, rule, active)
            lines = [
                f"# Elimination at the end of the run: `{path.name}`, "
                + (f"population {population}, " if population else "")
                + f"seed {seed}",
                "",
                f"Command: `python -m experiments.elimination_state {path}"
                + (f" --margin {rule.margin:g}`" if rule.margin else "`"),
                "",
                f"T_n = {rule.stable_episodes}, T_l = {rule.stability_threshold:g} (TD errors as the run normalised "
                f"them), margin z = {rule.margin:g}. `stable`: condition (a), the last T_n TD errors all below T_l. "
                "`looser_and_better`: the active members strictly looser with a higher mean return (by more than z "
                "standard errors when z > 0), condition (b).",
                "",
                markdown_table(table, index=False, floatfmt=".4g"),
                "",
            ]
            if not fired.empty:
                lines += [
                    "Eliminations that fired during the run:",
                    "",
                    markdown_table(fired[["member", "eliminated_at_timestep", "eliminated_reason"]], index=False),
                    "",
                    "The evidence behind condition (b): the difference of the two mean returns in standard errors "
                    "(`z`; `se_by_approx` is approximate, see `evidence_table`). A margin of one standard error "
                    "would have kept the members with `z < 1`.",
                    "",
                    markdown_table(evidence_table(group, fired, args.total_steps), index=False, floatfmt=".3g"),
                    "",
                ]
            stem = path.name.split(".")[0] + (f".{population}" if population else "")
            out = path.with_name(stem + f".seed{seed}.elimination.md")
            out.write_text("\n".join(lines))
            print("\n".join(lines))


if __name__ == "__main__":
    main()
