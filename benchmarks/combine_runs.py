"""Combine ``beyond_pilots`` runs made separately (one seed or one algorithm per run) into one report.

A small machine runs the 300k-step benchmark a seed or an algorithm at a time; this reads their CSVs and gives,
per population and algorithm, the mean greedy success over seeds at every checkpoint with a 95% percentile
bootstrap interval over seeds, and the area under the mean curve (trapezoids over the checkpoints, from 0 at step
0) with its ratio to QRDQN's. QRDQN's runs learn without the pilots, so they are matched to every population.

Writes ``--out`` (markdown) with the commands of the runs it read.

    python -m benchmarks.combine_runs benchmarks/results/hrlpc_outside_300k.csv \\
        benchmarks/results/hrlpc_outside_300k_s12.csv benchmarks/results/qrdqn_tuned_300k.csv \\
        --out benchmarks/results/outside_300k.md
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np
import pandas as pd

from sb3_hrlpc.common.reporting import markdown_table


def bootstrap_ci(values: np.ndarray, rng: np.random.Generator, n: int = 2000) -> tuple[float, float]:
    """95% percentile bootstrap interval of the mean of ``values``."""
    means = rng.choice(values, size=(n, len(values))).mean(axis=1)
    return float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def area(curve: pd.Series) -> float:
    """Area under a success curve indexed by env step, from 0 at step 0, per env step (a mean success rate)."""
    steps = np.concatenate([[0], curve.index.to_numpy(dtype=float)])
    values = np.concatenate([[0.0], curve.to_numpy(dtype=float)])
    return float(np.trapezoid(values, steps) / steps[-1])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("csv", nargs="+", type=pathlib.Path, help="beyond_pilots result CSVs")
    parser.add_argument("--out", type=pathlib.Path, required=True)
    args = parser.parse_args(argv)
    table = pd.concat([pd.read_csv(path) for path in args.csv], ignore_index=True)
    table = table.drop_duplicates(["population", "algorithm", "seed", "timestep_bin"])
    rng = np.random.default_rng(0)
    lines = ["# beyond_pilots runs combined", "", "Runs read:", ""]
    lines += [f"- `{command}`" for command in table["command"].unique()]
    peers = table[table["algorithm"] == "QRDQN"]
    for population in sorted(table.loc[table["algorithm"] != "QRDQN", "population"].unique()):
        part = pd.concat([table[(table["population"] == population) & (table["algorithm"] != "QRDQN")], peers])
        rows, areas = [], {}
        for algorithm, runs in part.groupby("algorithm", sort=False):
            curves = runs.pivot_table(index="timestep_bin", columns="seed", values="success")
            mean = curves.mean(axis=1)
            areas[algorithm] = area(mean)
            for step, values in curves.iterrows():
                low, high = bootstrap_ci(values.dropna().to_numpy(), rng)
                rows.append(
                    dict(
                        algorithm=algorithm,
                        timestep=int(step),
                        seeds=int(values.notna().sum()),
                        success=f"{values.mean():.2f} [{low:.2f}, {high:.2f}]",
                        per_seed=" ".join(f"{v:.2f}" for v in values.dropna()),
                    )
                )
        lines += ["", f"## Population `{population}`", "", markdown_table(pd.DataFrame(rows), index=False), ""]
        q = areas.get("QRDQN")
        for algorithm, value in areas.items():
            ratio = f", {value / q:.2f}x QRDQN's" if q and algorithm != "QRDQN" else ""
            lines.append(f"- {algorithm}: area under the mean curve {value:.3f}{ratio}")
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
