"""Reference numbers for a change that must not change behaviour (a refactor, a move, a rename).

It runs the user paths end to end on small, seeded work and writes every number they produce to one JSON file:

- ``hrlpc train`` for a few thousand steps: the member table and a digest of the trained Q-values on fixed states;
- ``hrlpc evaluate`` of that model and of the shipped copilot: every row of the results table;
- ``hrlpc tune`` of that model on a fresh SQLite study: every trial's (alpha, beta) and value;
- the Python API: ``HRLPC(...).learn(...)`` and ``evaluate_shared_control`` of ``SharedControlPolicy(model, 0.6, 0.3)``.

Run it before and after the change and compare the two files (``--compare``)::

    python -m benchmarks.reference_numbers --out /tmp/before.json        # on the old commit
    python -m benchmarks.reference_numbers --out /tmp/after.json --compare /tmp/before.json

It imports nothing from the other benchmarks, so ``python benchmarks/reference_numbers.py ...`` runs too (on a commit
older than the benchmarks package, for one). It takes about two minutes on one core. Numbers are compared exactly,
not within a tolerance.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


def _hrlpc(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "sb3_hrlpc", *args], check=True, stdout=subprocess.DEVNULL)


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def _digest(array: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(array, dtype=np.float64).tobytes()).hexdigest()[:16]


def _probe_states() -> np.ndarray:
    rng = np.random.default_rng(123)
    states = rng.uniform(-1.0, 1.0, size=(32, 9)).astype(np.float32)
    states[:, 6:8] = rng.integers(0, 2, size=(32, 2))
    return states


def cli_numbers(work: Path) -> dict[str, Any]:
    """Train, evaluate and tune through the command line."""
    from sb3_hrlpc.hrlpc import HRLPC

    train = work / "train"
    _hrlpc("train", "--timesteps", "3000", "--seed", "0", "--verbose", "0", "--out", str(train))
    model = HRLPC.load(train / "hrlpc_model.zip")
    numbers: dict[str, Any] = {
        "train_members": [
            [m.name, bool(m.active), int(m.n_episodes), round(float(m.mean_return), 9)] for m in model.members
        ],
        "train_q_digest": _digest(
            np.stack([model.q_values(_probe_states(), member=k) for k in range(len(model.members))])
        ),
    }
    _hrlpc("evaluate", "--model", str(train / "hrlpc_model.zip"), "--episodes", "2", "--out", str(work / "eval"))
    numbers["evaluate_model"] = _rows(work / "eval" / "shared_control.csv")
    _hrlpc("evaluate", "--episodes", "2", "--out", str(work / "eval_shipped"))
    numbers["evaluate_shipped"] = _rows(work / "eval_shipped" / "shared_control.csv")
    _hrlpc(
        "tune", "--model", str(train / "hrlpc_model.zip"), "--trials", "4", "--episodes", "1",
        "--storage", f"sqlite:///{work / 'tune.db'}", "--out", str(work / "tune"),
    )  # fmt: skip
    varying = ("datetime", "duration", "user_attrs_worker")  # wall-clock times and the worker's pid
    numbers["tune_trials"] = [
        {k: v for k, v in row.items() if not k.startswith(varying)} for row in _rows(work / "tune" / "trials.csv")
    ]
    return numbers


def api_numbers() -> dict[str, Any]:
    """Train and evaluate through the Python API, as the README does."""
    import gymnasium as gym

    import sb3_hrlpc  # noqa: F401
    from sb3_hrlpc import HRLPC, SharedControlPolicy
    from sb3_hrlpc.constraints import graded_constraint_family
    from sb3_hrlpc.envs import HumanFeedback
    from sb3_hrlpc.pilots import pilot_population, volunteer_population
    from sb3_hrlpc.shared_control import evaluate_shared_control

    env = HumanFeedback(gym.make("sb3_hrlpc/LunarLanderTarget-v0"))
    model = HRLPC(
        "MlpPolicy", env, graded_constraint_family(pilot_population()[:5]), learning_starts=500, gradient_steps=8,
        compile_loss=False, seed=0,
    )  # fmt: skip
    model.learn(2000)
    copilot = SharedControlPolicy(model, alpha=0.6, beta=0.3)
    results = evaluate_shared_control(copilot, volunteer_population()[:3], n_episodes=2, seed=0)
    return {
        "api_members": [[m.name, int(m.n_episodes), round(float(m.mean_return), 9)] for m in model.members],
        "api_q_digest": _digest(model.q_values(_probe_states())),
        "api_evaluation": [
            {k: (round(v, 9) if isinstance(v, float) else v) for k, v in row.items()} for row in results.rows
        ],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="JSON file for the numbers")
    parser.add_argument("--compare", default=None, help="an earlier JSON file: exit 1 unless every number is equal")
    args = parser.parse_args(argv)
    import torch as th

    th.set_num_threads(1)
    with tempfile.TemporaryDirectory() as work:
        numbers = {**cli_numbers(Path(work)), **api_numbers()}
    Path(args.out).write_text(json.dumps(numbers, indent=1, default=str))
    print(f"wrote {args.out}")
    if args.compare:
        before = json.loads(Path(args.compare).read_text())
        after = json.loads(Path(args.out).read_text())
        differ = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
        for key in differ:
            print(f"DIFFERS: {key}")
        print("identical" if not differ else f"{len(differ)} of {len(before)} entries differ")
        return 1 if differ else 0
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
