"""How often shared control lands beside the pad on the outside designs, read from committed trust-check results.

The rows ``no trust, decoder remembers pilots`` of ``trust_choice_check_patience1.csv`` and
``trust_choice_tune_patience1.csv`` are the shipped copilot's settings (30 episodes per pilot, in order, outcomes
told); the pilots of the five outside designs no decoder was built on are grouped by design (``outside`` =
``held_out``, ``glide`` = ``held_out_2``, ``planner`` = ``held_out_3``, ``phase`` = ``held_out_4``, ``gaze`` =
``held_out_5``). Episode-weighted ``off_target_rate``, shared and alone, beside the shared win rate and
fidelity. Writes ``beside_the_pad.md``.

    python -m experiments.beside_the_pad
"""

from __future__ import annotations

import pathlib

import pandas as pd

from sb3_hrlpc.common.reporting import markdown_table

RESULTS = pathlib.Path(__file__).parent / "results"
FILES = ("trust_choice_check_patience1.csv", "trust_choice_tune_patience1.csv")
DESIGNS = {
    "outside": "held_out",
    "glide": "held_out_2",
    "planner": "held_out_3",
    "phase": "held_out_4",
    "gaze": "held_out_5",
}
SETTINGS = {"no trust, decoder remembers pilots": "shared", "pilot alone": "alone"}


def main() -> None:
    table = pd.concat([pd.read_csv(RESULTS / name) for name in FILES], ignore_index=True)
    table["design"] = table["pilot"].str.split("_").str[0]
    table = table[table["design"].isin(DESIGNS) & table["setting"].isin(SETTINGS)]
    table["beside"] = table["off_target_rate"] * table["n_episodes"]
    grouped = table.groupby(["design", "setting"])[["beside", "n_episodes"]].sum()
    rates = (grouped["beside"] / grouped["n_episodes"]).unstack("setting").rename(columns=SETTINGS)
    shared = table[table["setting"] == "no trust, decoder remembers pilots"]
    rates["shared win"] = shared.groupby("design")["win_rate"].mean()
    rates["shared fidelity"] = shared.groupby("design")["fidelity"].mean()
    rates.index = [f"{d} ({DESIGNS[d]})" for d in rates.index]
    totals = table.groupby("setting")[["beside", "n_episodes"]].sum()
    overall = (totals["beside"] / totals["n_episodes"]).rename(SETTINGS)
    lines = [
        "# Shared episodes landing beside the pad, on the outside designs",
        "",
        "Command: `python -m experiments.beside_the_pad` (reads " + ", ".join(f"`{f}`" for f in FILES) + ")",
        "",
        markdown_table(rates.reset_index(names="design"), index=False, floatfmt=".3f"),
        "",
        f"All {table['pilot'].nunique()} pilots: shared {overall['shared']:.3f}, alone {overall['alone']:.3f}.",
    ]
    (RESULTS / "beside_the_pad.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
