import argparse
import json
import os
import pathlib
import re
import subprocess
import sys
import tempfile
import zipfile

import pandas as pd
import pytest

import sb3_hrlpc.shared_control.evaluation as evaluation_module
import sb3_hrlpc.tuning.objective as objective_module
from sb3_hrlpc import HRLPC, SharedControlPolicy
from sb3_hrlpc.cli import build_parser, main
from sb3_hrlpc.cli.common import CommandError
from sb3_hrlpc.pilots import volunteer_population
from sb3_hrlpc.shared_control import OutcomeTrust
from sb3_hrlpc.shared_control.intent import PriorMeanDecoder

REPO = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def in_a_fresh_working_folder(tmp_path_factory, monkeypatch):
    """Commands given no --out write in a fresh working folder: never in the repository, and never refused because
    an earlier run left its outputs there."""
    monkeypatch.chdir(tmp_path_factory.mktemp("cwd"))


@pytest.mark.parametrize("command", ["demo", "train", "train-decoder", "calibrate", "evaluate", "tune", "play"])
def test_every_command_has_help(command, capsys):
    with pytest.raises(SystemExit) as exit_info:
        build_parser().parse_args([command, "--help"])
    assert exit_info.value.code == 0
    assert "usage: hrlpc" in capsys.readouterr().out


@pytest.mark.slow
def test_demo_runs_end_to_end_and_says_where_its_outputs_went(tmp_path, capsys):
    out = tmp_path / "demo"
    code = main(["demo", "--timesteps", "1200", "--episodes", "1", "--pilot-episodes", "1", "--out", str(out)])
    assert code == 0
    printed = capsys.readouterr().out
    outputs = ("pilots.csv", "hrlpc_model.zip", "copilot.zip", "trade_off.csv", "shared_control.csv")
    for name in (*outputs, "shared_control.png"):
        assert (out / name).exists(), name
        assert name in printed
    assert any((out / "tensorboard").rglob("events.out.tfevents.*"))
    assert "Mean over volunteers" in printed
    trade_off = pd.read_csv(out / "trade_off.csv")
    assert set(trade_off["min_q_range"]) == {0.0, 8.0}  # the paper's rule and the shipped copilot's floor
    assert set(trade_off["cost_memory"].astype(str)) == {"none", "0.5"}  # and its cost budget
    assert set(trade_off["override_action"]) == {"member", "best"}  # the default and the paper's rule
    assert "told the target" in " ".join(printed.split())  # the agent alone knows what shared control must infer


@pytest.mark.slow
def test_train_then_evaluate_from_the_command_line(tmp_path, capsys):
    assert (
        main(
            [
                "train",
                "--timesteps",
                "600",
                "--learning-starts",
                "300",
                "--constraints",
                "singles",
                "--verbose",
                "0",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    model = tmp_path / "hrlpc_model.zip"
    assert model.exists()
    assert (
        main(
            [
                "evaluate",
                "--model",
                str(model),
                "--episodes",
                "1",
                "--decoder",
                "prior",
                "--out",
                str(tmp_path / "eval"),
            ]
        )
        == 0
    )
    assert (tmp_path / "eval" / "shared_control.csv").exists()
    assert "pilot_01_expert" in capsys.readouterr().out  # the member table of 11 members


# ---------------------------------------------------------------------------- the CLI loses nothing, no tracebacks
TINY_TRAIN = ["--timesteps", "100", "--learning-starts", "50", "--constraints", "unconstrained", "--verbose", "0"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny HRLPC model trained through the CLI, and a copilot file made from it."""
    out = tmp_path_factory.mktemp("trained")
    assert main(["train", *TINY_TRAIN, "--out", str(out)]) == 0
    model_path = out / "hrlpc_model.zip"
    copilot_path = out / "copilot.pkl"
    SharedControlPolicy(HRLPC.load(model_path), alpha=0.6, beta=0.3, intent=PriorMeanDecoder()).save(copilot_path)
    return model_path, copilot_path


def one_line_error(capsys, code, argv):
    """Run the CLI and return its only stderr line, after checking the exit code and that no traceback shows."""
    assert main(argv) == code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["evaluate", "--model", "{zip}", "--alpha", "1.5"], "--alpha: must be between 0 and 1"),
        (["evaluate", "--model", "{pkl}", "--beta", "-0.1"], "--beta: must be between 0 and 1"),
        (["evaluate", "--model", "{zip}", "--episodes", "0"], "--episodes: must be a whole number >= 1"),
        (
            ["evaluate", "--model", "{zip}", "--cost-memory", "1"],
            r"--cost-memory: must be 'none' or a number in \[0",
        ),
        (["evaluate", "--model", "{zip}", "--trust", "2"], "--trust: must be between 0 and 1"),
        (["evaluate", "--model", "{zip}", "--trust", "0.9", "--trust-patience", "0"], "--trust-patience: must be a"),
        (
            ["evaluate", "--model", "{zip}", "--trust-patience", "3"],
            "--trust-patience sets an option of the trust, but this "
            "copilot has no trust of its own; give --trust BETA_C too, or drop it",
        ),
        (["evaluate", "--model", "{zip}", "--trust-relax-budget"], "--trust-relax-budget sets an option of the trust"),
        (
            ["evaluate", "--model", "{zip}", "--trust", "none", "--trust-probation", "3"],
            "--trust-probation sets an option of the trust, but --trust none turns the trust off",
        ),
        (["evaluate", "--model", "{zip}", "--decoder", "prior", "--remember-pilots"], "needs a Bayesian decoder"),
        (["evaluate", "--model", "{zip}", "--member", "bogus"], "--member 'bogus': No member named 'bogus'"),
        (["evaluate", "--model", "{pkl}", "--member", "bogus"], "--member 'bogus': No member 'bogus'"),
        (["evaluate", "--model", "{dir}"], r"is a folder \(did you mean"),
        (["evaluate", "--model", "{dir}/nothing.zip"], "no such file"),
        (["evaluate", "--model", "{zip}", "--decoder", "{zip}"], "is not a saved intent decoder"),
        (["evaluate", "--model", "{zip}", "--decoder", "{dir}"], "--decoder .* is a folder"),
        (["train", "--n-envs", "0"], "--n-envs: must be a whole number >= 1, got 0"),
        (["train", "--learning-starts", "-1"], "--learning-starts: must be a whole number >= 0, got -1"),
        (["train", "--timesteps", "0"], "--timesteps: must be a whole number >= 1"),
        (["train", "--out", "{dir}"], "already exists; pass --overwrite"),
        (["tune", "--model", "{zip}", "--total-trials", "0"], "--total-trials: must be a whole number >= 1"),
        (["tune", "--model", "{zip}", "--max-crash-rate", "0.1"], "add --trade-off"),
        (["demo", "--timesteps", "0"], "--timesteps: must be a whole number >= 1"),
        (["train", "--timesteps", "lots"], "--timesteps: must be a whole number, got 'lots'"),
        # output paths are checked before any work starts (a file where a folder must be, or the reverse)
        (["evaluate", "--model", "{zip}", "--out", "{zip}"], "--out: .* is a file; give a folder"),
        (["tune", "--model", "{zip}", "--out", "{zip}/sub"], "--out: .* cannot be made: .* is a file, not a folder"),
        (["train", "--out", "{zip}/sub"], "--out: .* cannot be made: .* is a file, not a folder"),
        (["demo", "--out", "{zip}"], "--out: .* is a file; give a folder"),
        (["calibrate", "--out", "{zip}/c.decoder.zip"], "--out: .* cannot be written: .* is a file, not a folder"),
        (["train-decoder", "--out", "{dir}"], "--out: .* is a folder; give a file's path"),
        (["play", "--record", "{zip}/flights.jsonl"], "--record: .* cannot be written: .* is a file"),
        (["play", "--log", "{dir}"], "--log: .* is a folder; give a file's path"),
        (["play", "--save-decoder", "{dir}"], "--save-decoder: .* is a folder; give a file's path"),
        (["tune", "--model", "{zip}", "--grace-period", "5"], "--grace-period \\(5 s\\) must be longer than --heart"),
        (["tune", "--model", "{zip}", "--study-name", " "], "--study-name is empty"),
        (["play", "--solo", "--alpha", "0", "--decoder", "adaptive"], "--solo .* --alpha, --decoder would do nothing"),
        (["play", "--solo", "--trust", "none", "--cost-memory", "none"], "--solo .* --cost-memory, --trust would do"),
        (["train-decoder", "--episodes", "1", "--out", "{dir}/d.decoder.zip"], "--episodes 1: Too few episodes"),
    ],
)
def test_a_mistake_is_one_line_and_an_exit_code_not_a_traceback(trained, capsys, argv, message):
    model_path, copilot_path = trained
    paths = {"zip": str(model_path), "pkl": str(copilot_path), "dir": str(model_path.parent)}
    line = one_line_error(capsys, 2, [a.format(**paths) for a in argv])
    assert line.startswith(f"hrlpc {argv[0]}")
    assert re.search(message, line), line


def test_a_damaged_copilot_file_says_so_in_one_line(trained, tmp_path, capsys):
    _, copilot_path = trained
    with zipfile.ZipFile(copilot_path) as source:
        parts = {name: source.read(name) for name in source.namelist()}
    damaged = tmp_path / "damaged.pkl"
    with zipfile.ZipFile(damaged, "w") as target:
        for name, data in parts.items():  # the weights cut in half, the configuration intact
            target.writestr(name, data[: len(data) // 2] if name.endswith(".safetensors") else data)
    line = one_line_error(capsys, 2, ["evaluate", "--model", str(damaged)])
    assert "BytesIO" not in line and "damaged.pkl" in line
    truncated = tmp_path / "truncated.pkl"
    truncated.write_bytes(copilot_path.read_bytes()[:100])
    line = one_line_error(capsys, 2, ["evaluate", "--model", str(truncated)])
    assert "truncated.pkl" in line and "BytesIO" not in line


def test_trust_options_without_trust_change_the_trust_saved_in_the_copilot_file(tmp_path):
    from sb3_hrlpc.cli.copilot import load_copilot

    saved = SharedControlPolicy.pretrained(trust=OutcomeTrust(beta=0.9, min_q_range=2.0))
    path = str(saved.save(tmp_path / "with_trust.zip"))
    args = build_parser().parse_args(["evaluate", "--model", path, "--trust-patience", "3", "--trust-probation", "4"])
    trust = load_copilot(args).trust.to_dict()
    assert trust == {**saved.trust.to_dict(), "patience": 3, "probation": 4}  # its beta_c and the rest kept
    with pytest.raises(CommandError, match="has no trust of its own"):  # the shipped copilot has none
        load_copilot(build_parser().parse_args(["evaluate", "--trust-patience", "3"]))
    args = build_parser().parse_args(["evaluate", "--trust", "0.8", "--trust-patience", "3"])
    assert load_copilot(args).trust.to_dict() == OutcomeTrust(beta=0.8, patience=3).to_dict()  # a new trust


def test_trust_options_can_turn_a_saved_setting_off():
    from sb3_hrlpc.cli.copilot import UNSET, trust_from_args

    saved = OutcomeTrust(beta=0.9, patience=3, cost_memory=0.5, relax_budget=True, probation=2)
    argv = ["play", "--trust-patience", "never", "--trust-probation", "never", "--trust-cost-memory", "none"]
    trust = trust_from_args(build_parser().parse_args([*argv, "--no-trust-relax-budget"]), saved)
    assert trust.to_dict() == OutcomeTrust(beta=0.9).to_dict()  # every setting off, beta_c kept
    assert trust_from_args(build_parser().parse_args(["play"]), saved) is UNSET  # nothing given: the copilot's own


def test_tune_builds_the_copilot_it_tunes_with_the_arbitrations_options(trained):
    from sb3_hrlpc.cli.copilot import load_copilot

    model_path, _ = trained
    argv = ["tune", "--model", str(model_path), "--min-q-range", "8", "--cost-memory", "0.5"]
    args = build_parser().parse_args([*argv, "--override-action", "member", "--trust", "0.9"])
    copilot = load_copilot(args)
    assert (copilot.min_q_range, copilot.cost_memory, copilot.override_action) == (8.0, 0.5, "member")
    assert copilot.trust.beta == 0.9
    with pytest.raises(SystemExit):  # alpha and beta are what tune searches
        build_parser().parse_args([*argv, "--alpha", "0.5"])


def test_the_list_of_copilot_options_is_the_options_the_commands_build_the_copilot_with():
    from sb3_hrlpc.cli.copilot import COPILOT_OPTION_DESTS

    def dests(command):
        parser = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
        return {a.dest for a in parser._actions}

    own = {"help", "threads", "solo", "episodes", "seed", "max_steps", "log", "record", "save_decoder"}
    assert dests("play") - own == set(COPILOT_OPTION_DESTS)  # what --solo refuses is what play's copilot reads


def test_version_names_the_package_version(capsys):
    from sb3_hrlpc import __version__

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"hrlpc (sb3_hrlpc) {__version__}"


def test_tune_with_reddys_rule_names_the_copilots_trust_and_runs_without_it(tmp_path, capsys):
    with_trust = str(SharedControlPolicy.pretrained(trust=OutcomeTrust(beta=1.0)).save(tmp_path / "trusting.zip"))
    argv = ["tune", "--model", with_trust, "--rule", "reddy", "--trials", "1", "--episodes", "1", "--storage", "memory"]
    line = one_line_error(capsys, 2, [*argv, "--out", str(tmp_path / "a")])
    assert "learns whom to trust" in line and "--trust none" in line
    assert not (tmp_path / "a").exists()  # refused before any trial, and nothing left behind
    assert main([*argv, "--trust", "none", "--out", str(tmp_path / "b")]) == 0
    assert (tmp_path / "b" / "trials.csv").exists()


def test_tune_on_a_storage_that_cannot_be_opened_exits_1_and_leaves_no_out_folder(tmp_path, capsys):
    from sb3_hrlpc.shared_control.policy import pretrained_copilot_path

    argv = ["tune", "--model", str(pretrained_copilot_path()), "--trials", "1", "--episodes", "1"]
    argv += ["--storage", "postgresql://nobody@127.0.0.1:1/x", "--out", str(tmp_path / "out")]
    line = one_line_error(capsys, 1, argv)
    assert "Cannot open the Optuna storage" in line
    assert not (tmp_path / "out").exists()


def test_train_with_a_flight_file_that_is_not_one_leaves_no_out_folder(tmp_path, capsys):
    (tmp_path / "notes.jsonl").write_text("not a flight\n")
    argv = ["train", "--constraints-from", str(tmp_path / "notes.jsonl"), "--timesteps", "10"]
    line = one_line_error(capsys, 2, [*argv, "--out", str(tmp_path / "out")])
    assert "--constraints-from" in line
    assert not (tmp_path / "out").exists()


def test_play_and_evaluate_without_a_model_say_when_no_copilot_is_shipped(monkeypatch, capsys):
    from sb3_hrlpc.shared_control import policy as policy_module

    monkeypatch.setattr(policy_module, "pretrained_copilot_path", lambda: None)
    for command in ("play", "evaluate"):
        line = one_line_error(capsys, 2, [command, "--episodes", "1"])
        assert re.search(f"hrlpc {command}: no --model given and .*ships no pretrained copilot", line)


def test_member_and_decoder_apply_to_a_copilot_file_too(trained, monkeypatch):
    _, copilot_path = trained
    seen = {}

    def record(policy, *args, **kwargs):
        seen["policy"] = policy
        raise KeyboardInterrupt  # stop before flying: only the policy handed over matters here

    monkeypatch.setattr(evaluation_module, "evaluate_shared_control", record)
    argv = ["evaluate", "--model", str(copilot_path), "--member", "0", "--decoder", "bayes", "--alpha", "0.25"]
    assert main(argv) == 130
    policy = seen["policy"]
    assert (policy.alpha, policy.beta) == (0.25, 0.3)  # beta: the saved value
    assert policy.member == "unconstrained"  # index 0, given as a number
    assert type(policy.intent).__name__ == "BayesianIntentDecoder"  # not the saved PriorMeanDecoder


def test_decoder_gain_tolerant_gives_the_default_models_and_the_gain_variants(trained, monkeypatch):
    _, copilot_path = trained
    seen = {}

    def record(policy, *args, **kwargs):
        seen["policy"] = policy
        raise KeyboardInterrupt

    monkeypatch.setattr(evaluation_module, "evaluate_shared_control", record)
    assert main(["evaluate", "--model", str(copilot_path), "--decoder", "gain-tolerant", "--remember-pilots"]) == 130
    intent = seen["policy"].intent
    assert len(intent.pilot_models) == 160 and intent.model_weights[:10].sum() == pytest.approx(0.5)
    assert intent.remember_pilots


def test_override_action_and_cost_memory_keep_the_files_values_unless_given(trained, monkeypatch, tmp_path):
    _, copilot_path = trained
    seen = []

    def record(policy, *args, **kwargs):
        seen.append(policy)
        raise KeyboardInterrupt

    monkeypatch.setattr(evaluation_module, "evaluate_shared_control", record)
    saved = SharedControlPolicy.load(copilot_path, min_q_range=5.0, override_action="member", cost_memory=0.8)
    path = saved.save(tmp_path / "budget.zip")
    assert main(["evaluate", "--model", str(path)]) == 130
    assert (seen[-1].override_action, seen[-1].cost_memory) == ("member", 0.8)
    assert main(["evaluate", "--model", str(path), "--cost-memory", "none", "--override-action", "best"]) == 130
    assert (seen[-1].override_action, seen[-1].cost_memory, seen[-1].min_q_range) == ("best", None, 5.0)
    assert main(["evaluate", "--model", str(copilot_path), "--cost-memory", "0.5", "--min-q-range", "3"]) == 130
    assert (seen[-1].cost_memory, seen[-1].min_q_range) == (0.5, 3.0)


def test_trust_keeps_the_files_value_unless_given(trained, monkeypatch, tmp_path):
    from sb3_hrlpc.shared_control import OutcomeTrust

    _, copilot_path = trained
    seen = []

    def record(policy, *args, **kwargs):
        seen.append(policy)
        raise KeyboardInterrupt

    monkeypatch.setattr(evaluation_module, "evaluate_shared_control", record)
    path = SharedControlPolicy.load(copilot_path, trust=OutcomeTrust(0.85, patience=3)).save(tmp_path / "trust.zip")
    assert main(["evaluate", "--model", str(path)]) == 130
    assert seen[-1].trust.to_dict() == {
        "beta": 0.85,
        "min_q_range": 0.0,
        "patience": 3,
        "cost_memory": None,
        "relax_budget": False,
        "probation": None,
    }
    assert main(["evaluate", "--model", str(path), "--trust", "none"]) == 130
    assert seen[-1].trust is None
    assert main(["evaluate", "--model", str(copilot_path), "--trust", "0.9", "--trust-patience", "5"]) == 130
    assert seen[-1].trust.to_dict() == {
        "beta": 0.9,
        "min_q_range": 0.0,
        "patience": 5,
        "cost_memory": None,
        "relax_budget": False,
        "probation": None,
    }
    assert main(["evaluate", "--model", str(copilot_path), "--trust", "0.9"]) == 130
    assert seen[-1].trust.patience is None
    assert main(["evaluate", "--model", str(copilot_path), "--trust", "0.8", "--trust-cost-memory", "0.5"]) == 130
    assert (seen[-1].trust.cost_memory, seen[-1].cautious_budget.memory) == (0.5, 0.5)
    assert main(["evaluate", "--model", str(copilot_path), "--trust", "0.8", "--trust-relax-budget"]) == 130
    assert seen[-1].trust.relax_budget is True
    assert main(["evaluate", "--model", str(copilot_path), "--trust", "1", "--trust-probation", "4"]) == 130
    assert seen[-1].trust.probation == 4
    assert main(["evaluate", "--model", str(copilot_path), "--decoder", "bayes", "--remember-pilots"]) == 130
    assert seen[-1].intent.remember_pilots is True and seen[-1].learns_from_outcomes


def test_ctrl_c_is_exit_130_and_one_line(trained, monkeypatch, capsys):
    model_path, _ = trained

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(evaluation_module, "evaluate_shared_control", interrupted)
    line = one_line_error(capsys, 130, ["evaluate", "--model", str(model_path)])
    assert line == "hrlpc evaluate: interrupted (Ctrl-C)."


def test_train_refuses_to_replace_a_model_and_keeps_an_interrupted_run_apart(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    assert main(["train", *TINY_TRAIN, "--out", str(out)]) == 0
    model = out / "hrlpc_model.zip"
    first = model.read_bytes()
    assert sorted(p.name for p in out.iterdir()) == ["hrlpc_model.zip", "tensorboard"]  # no temporary file left
    # without --overwrite the model is never replaced, and nothing is trained
    assert "already exists" in one_line_error(capsys, 2, ["train", *TINY_TRAIN, "--out", str(out)])
    assert model.read_bytes() == first

    learn = HRLPC.learn

    def learn_then_ctrl_c(self, total_timesteps, **kwargs):
        learn(self, 60, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(HRLPC, "learn", learn_then_ctrl_c)
    line = one_line_error(capsys, 130, ["train", *TINY_TRAIN, "--out", str(out), "--overwrite"])
    (checkpoint,) = out.glob("hrlpc_model.interrupted_at_*_steps.zip")
    steps = HRLPC.load(checkpoint).num_timesteps
    assert checkpoint.name == f"hrlpc_model.interrupted_at_{steps}_steps.zip" and 60 <= steps < 100
    assert f"interrupted after {steps} of 100 steps" in line and str(checkpoint) in line and "untouched" in line
    assert model.read_bytes() == first  # Ctrl-C even with --overwrite leaves the finished model as it was

    def learn_then_fail(self, total_timesteps, **kwargs):
        learn(self, 60, **kwargs)
        raise RuntimeError("a bug in a callback")

    monkeypatch.setattr(HRLPC, "learn", learn_then_fail)
    with pytest.raises(RuntimeError, match="a bug in a callback"):  # a real bug keeps its traceback ...
        main(["train", *TINY_TRAIN, "--out", str(tmp_path / "failed")])
    assert "partly trained model is kept" in capsys.readouterr().err  # ... and its partly trained model
    assert len(list((tmp_path / "failed").glob("hrlpc_model.interrupted_at_*_steps.zip"))) == 1
    assert not (tmp_path / "failed" / "hrlpc_model.zip").exists()

    monkeypatch.setattr(HRLPC, "learn", learn)
    assert main(["train", *TINY_TRAIN, "--seed", "1", "--out", str(out), "--overwrite"]) == 0
    assert model.read_bytes() != first  # --overwrite replaces it once training has finished


@pytest.mark.parametrize("command", ["train", "train-decoder", "calibrate", "evaluate", "tune"])
def test_every_option_has_help_and_its_default(command):
    subparsers = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    parser = subparsers.choices[command]
    text = parser.format_help()
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        assert action.help, f"{command} {action.option_strings} has no help"
        flag = isinstance(action, argparse._StoreTrueAction)
        if not (flag or action.required):
            shown = parser._get_formatter()._expand_help(action)
            assert "default" in shown, f"{command} {action.option_strings}: no default in {shown!r}"
    if command == "train":
        assert "(default: 200000)" in " ".join(text.split())


def test_play_help_says_which_keys_fly_the_lander(capsys):
    assert main(["play", "--help"]) == 0
    out = capsys.readouterr().out
    for key in ("UP", "LEFT", "RIGHT", "ESC"):
        assert key in out
    assert "main engine" in out


def test_threads_works_before_and_after_the_command():
    parser = build_parser()
    assert parser.parse_args(["train"]).threads == 1
    assert parser.parse_args(["--threads", "3", "train"]).threads == 3
    assert parser.parse_args(["train", "--threads", "4"]).threads == 4
    assert parser.parse_args(["evaluate", "--model", "m.zip", "--threads", "2"]).threads == 2


def test_evaluate_fits_a_120_column_terminal_without_cutting_names(trained, tmp_path, capsys, monkeypatch):
    model_path, _ = trained
    monkeypatch.setenv("COLUMNS", "120")
    argv = ["evaluate", "--model", str(model_path), "--episodes", "1", "--decoder", "prior", "--out", str(tmp_path)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    for pilot in volunteer_population():
        assert pilot.name in out  # every name whole, never volunte...
    assert "…" not in out and "..." not in out  # no cut cell, no truncated pandas frame
    table_lines = [line for line in out.splitlines() if "volunteer_" in line or "fidelity" in line]
    assert len(table_lines) > 12 * 3 and max(len(line) for line in table_lines) <= 120
    assert "fidelity" in out and "fidelity (mean)" in out
    assert (tmp_path / "shared_control.csv").read_text().splitlines()[0].count("fidelity") == 1


def test_tune_says_so_when_every_trial_scores_the_same(trained, tmp_path, capsys, monkeypatch):
    model_path, _ = trained

    class Flat:
        def __init__(self, pilots):
            self.rows = [{"pilot": n, "win_rate": 0.0, "crash_rate": 1.0, "fidelity": 0.5} for n in pilots]

    monkeypatch.setattr(objective_module, "evaluate_shared_control", lambda policy, pilots, *a, **k: Flat(pilots))
    argv = ["tune", "--model", str(model_path), "--trials", "3", "--storage", "memory", "--out", str(tmp_path)]
    assert main(argv) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "scored the same" in out and "none is saved as tuned" in out and "Best trial" not in out
    assert not (tmp_path / "copilot_tuned.zip").exists()
    assert (tmp_path / "trials.csv").exists()


def test_tune_keeps_the_copilots_own_setting_when_the_best_is_within_noise_and_writes_intervals(
    trained, tmp_path, capsys, monkeypatch
):
    model_path, _ = trained

    def scripted(win):
        class Rates:
            def __init__(self, policy, pilots):
                self.rows = [{"pilot": n, "win_rate": win(policy), "crash_rate": 0.0, "fidelity": 0.5} for n in pilots]

        return lambda policy, pilots, *a, **k: Rates(policy, pilots)

    # a little better than the copilot's own alpha = 0.6: within noise over 2 episodes of 12 volunteers
    monkeypatch.setattr(objective_module, "evaluate_shared_control", scripted(lambda p: 0.5 + 0.05 * (p.alpha != 0.6)))
    argv = ["tune", "--model", str(model_path), "--trials", "3", "--episodes", "2", "--storage", "memory"]
    assert main([*argv, "--pruner", "none", "--out", str(tmp_path / "near")]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "is not distinguishable from the copilot's own setting, baseline trial 0" in out
    assert "None is saved as tuned (the copilot keeps alpha = 0.600, beta = 0.600)" in out
    assert re.search(r"About (\d+) episodes per pilot \(instead of 2\) .* Try --episodes \1\.", out)
    assert not (tmp_path / "near" / "copilot_tuned.zip").exists()
    trials = pd.read_csv(tmp_path / "near" / "trials.csv")
    for column in ("win_rate_ci_low", "win_rate_ci_high", "crash_rate_ci_low", "crash_rate_ci_high", "score_se"):
        assert trials[column].dtype.kind == "f"
    assert (trials["win_rate_ci_low"] <= trials["user_attrs_win_rate"]).all()
    assert (trials["user_attrs_win_rate"] <= trials["win_rate_ci_high"]).all()
    assert (trials["win_rate_ci_low"] < trials["win_rate_ci_high"]).all()
    assert list(trials["n_episodes"]) == [2 * len(volunteer_population())] * 3
    assert list(trials["baseline"]) == [True, False, False] and trials.loc[0, "params_alpha"] == 0.6
    assert trials["best"].sum() == 1 and trials.loc[trials["best"], "rank"].tolist() == [1]
    # clearly better: every other alpha wins every episode, the copilot's own none
    monkeypatch.setattr(objective_module, "evaluate_shared_control", scripted(lambda p: float(p.alpha != 0.6)))
    assert main([*argv, "--pruner", "none", "--out", str(tmp_path / "far")]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "Better than the copilot's own setting (baseline trial 0, score 0.000) by +1.000, beyond noise" in out
    tuned = SharedControlPolicy.load(tmp_path / "far" / "copilot_tuned.zip")
    assert tuned.alpha != 0.6 and f"alpha = {tuned.alpha:.3f}" in out


def test_tune_trade_off_plots_the_pareto_front_and_ships_the_picked_trial(trained, tmp_path, capsys, monkeypatch):
    model_path, _ = trained

    class Scripted:  # win rate grows with alpha, fidelity falls with it: a real trade-off
        def __init__(self, policy, pilots):
            rates = {"win_rate": policy.alpha, "fidelity": 1.0 - policy.alpha**2, "crash_rate": 0.0}
            self.rows = [{"pilot": n, **rates} for n in pilots]

    monkeypatch.setattr(
        objective_module, "evaluate_shared_control", lambda policy, pilots, *a, **k: Scripted(policy, pilots)
    )
    argv = ["tune", "--model", str(model_path), "--trials", "6", "--trade-off", "--max-crash-rate", "0.2"]
    assert main([*argv, "--storage", "memory", "--out", str(tmp_path), "--decoder", "prior"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "highest fidelity within 0.05 of the best win rate" in out
    assert (tmp_path / "pareto_front.png").stat().st_size > 1000
    front = (tmp_path / "pareto_front.csv").read_text().splitlines()
    assert front[0].startswith("number,alpha,beta,win_rate,fidelity,crash_rate") and len(front) == 7  # all on it
    tuned = SharedControlPolicy.load(tmp_path / "copilot_tuned.zip")
    assert f"alpha = {tuned.alpha:.3f}" in out


def test_python_dash_m_gives_one_line_errors_with_threads_after_the_command(trained):
    model_path, _ = trained
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    argv = [sys.executable, "-m", "sb3_hrlpc", "evaluate", "--threads", "1", "--model", str(model_path.parent)]
    done = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=300, cwd=REPO)
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    assert done.stderr.strip().splitlines() == [done.stderr.strip()] and "is a folder" in done.stderr
    argv = [sys.executable, "-m", "sb3_hrlpc", "--threads", "1", "train", "--n-envs", "0"]
    done = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=300, cwd=REPO)
    assert done.returncode == 2 and done.stderr.strip() == (
        "hrlpc train: error: argument --n-envs: must be a whole number >= 1, got 0 (see hrlpc train --help)"
    )


def test_the_help_and_a_mistyped_option_answer_without_loading_torch():
    code = (
        "import sys; from sb3_hrlpc.cli import build_parser; build_parser(); import sb3_hrlpc; "
        "print('torch' in sys.modules, 'stable_baselines3' in sys.modules)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert done.stdout.split() == ["False", "False"], done.stderr


def test_train_and_demo_use_the_tuned_learner_unless_told_paper_settings():
    from sb3_hrlpc.cli import build_parser

    parser = build_parser()
    for command in ("train", "demo"):
        assert parser.parse_args([command]).paper_settings is False
        assert parser.parse_args([command, "--paper-settings"]).paper_settings is True


# ---------------------------------------------------------------------------- bad input is refused before any work
@pytest.mark.parametrize(
    "argv",
    [
        ["train", "--seed", "-1"],
        ["evaluate", "--seed", "-1"],
        ["demo", "--seed", "-1"],
        ["play", "--seed", "-1"],
        ["train-decoder", "--seed", "-1"],
        ["calibrate", "--pilot", "pilot_01_expert", "--check-seed", "-1"],
        ["tune", "--model", "m.zip", "--sampler-seed", "-1"],
        ["tune", "--model", "m.zip", "--seed", str(2**32)],
    ],
)
def test_a_seed_out_of_range_is_a_one_line_error_of_every_command(capsys, argv):
    line = one_line_error(capsys, 2, argv)
    assert re.search(r"seed: must be a whole number between 0 and 4294967295, got (-1|4294967296)", line), line


def takes_new_files(folder):
    try:
        tempfile.TemporaryFile(dir=folder).close()
    except OSError:
        return False
    return True


@pytest.fixture
def unwritable(tmp_path):
    """A folder no file can be written in: a read-only folder, or as root (who writes anywhere) /sys."""
    folder = tmp_path / "read_only"
    folder.mkdir()
    folder.chmod(0o500)
    candidates = [folder, pathlib.Path("/sys")]
    yield next((c for c in candidates if c.is_dir() and not takes_new_files(c)), None)
    folder.chmod(0o700)


def test_an_output_that_cannot_be_written_is_refused_before_any_work(trained, unwritable, capsys, monkeypatch):
    if unwritable is None:
        pytest.skip("no folder here refuses new files")
    model_path, _ = trained

    def never(*args, **kwargs):
        raise AssertionError("the work started although its output cannot be written")

    monkeypatch.setattr(evaluation_module, "evaluate_shared_control", never)
    monkeypatch.setattr(HRLPC, "learn", never)
    out = unwritable / "results"
    for argv in (
        ["evaluate", "--model", str(model_path), "--out", str(out)],
        ["tune", "--model", str(model_path), "--storage", "memory", "--out", str(out)],
        ["demo", "--out", str(out)],
        ["train", *TINY_TRAIN, "--out", str(out)],
        ["calibrate", "--pilot", "pilot_01_expert", "--out", str(out / "decoder.pt")],
        ["train-decoder", "--out", str(out / "decoder.pt")],
        ["play", "--log", str(out / "log.csv")],
    ):
        line = one_line_error(capsys, 2, argv)
        assert re.search(r"cannot be written: .* does not take new files", line), line
        assert not out.exists()


def test_tune_interrupted_by_ctrl_c_keeps_the_finished_trials_and_the_best_copilot(
    trained, tmp_path, capsys, monkeypatch
):
    model_path, _ = trained
    calls = []

    class Scripted:  # the score grows with alpha
        def __init__(self, policy, pilots):
            calls.append(policy.alpha)
            if len(calls) > 3 * 12:  # three trials of twelve volunteers finished, then Ctrl-C in the fourth
                raise KeyboardInterrupt
            self.rows = [{"pilot": n, "win_rate": policy.alpha, "crash_rate": 0.0, "fidelity": 0.5} for n in pilots]

    monkeypatch.setattr(
        objective_module, "evaluate_shared_control", lambda policy, pilots, *a, **k: Scripted(policy, pilots)
    )
    argv = ["tune", "--model", str(model_path), "--trials", "10", "--pruner", "none", "--storage", "memory"]
    assert main([*argv, "--out", str(tmp_path)]) == 130
    err = capsys.readouterr().err
    line = err.strip().splitlines()[-1]  # after the progress bar
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert line.startswith("hrlpc tune: interrupted (Ctrl-C) after 3 completed trials; kept the trials in")
    trials = pd.read_csv(tmp_path / "trials.csv")
    assert list(trials["state"]) == ["COMPLETE", "COMPLETE", "COMPLETE", "FAIL"]
    tuned = SharedControlPolicy.load(tmp_path / "copilot_tuned.zip")
    assert str(tmp_path / "copilot_tuned.zip") in line
    assert tuned.alpha == pytest.approx(trials.loc[trials["state"] == "COMPLETE", "params_alpha"].max())


def test_calibrate_refuses_a_flight_whose_target_is_not_a_number_naming_the_file_and_episode(tmp_path, capsys):
    from sb3_hrlpc.demonstrations import append_flights, record_flights
    from sb3_hrlpc.pilots import HeuristicPilot

    path = tmp_path / "me.jsonl"
    append_flights(path, record_flights(HeuristicPilot(), 2, seed=0, max_steps=20))
    first, second = path.read_text().splitlines()
    data = json.loads(second)
    data["target_x"] = float("nan")
    path.write_text(first + "\n" + json.dumps(data) + "\n")
    out = tmp_path / "decoder.pt"
    line = one_line_error(capsys, 2, ["calibrate", "--flights", str(path), "--out", str(out)])
    assert "me.jsonl, line 2" in line and "episode 2 of the file" in line and "target_x must be a finite" in line
    assert not out.exists()


def test_demo_evaluate_and_tune_refuse_to_replace_earlier_outputs_unless_overwrite(
    trained, tmp_path, capsys, monkeypatch
):
    model_path, _ = trained
    evaluate = ["evaluate", "--model", str(model_path), "--episodes", "1", "--decoder", "prior", "--out", str(tmp_path)]
    assert main(evaluate) == 0
    capsys.readouterr()  # its tables and progress bar
    first = (tmp_path / "shared_control.csv").read_bytes()
    assert "already exist; pass --overwrite to replace them" in one_line_error(capsys, 2, evaluate)
    assert (tmp_path / "shared_control.csv").read_bytes() == first
    assert main([*evaluate, "--seed", "1", "--overwrite"]) == 0
    capsys.readouterr()
    assert (tmp_path / "shared_control.csv").read_bytes() != first  # --overwrite replaces them

    monkeypatch.setattr(HRLPC, "learn", lambda *a, **k: pytest.fail("demo started although it would replace"))
    (tmp_path / "demo").mkdir()
    (tmp_path / "demo" / "trade_off.csv").write_text("earlier\n")
    line = one_line_error(capsys, 2, ["demo", "--out", str(tmp_path / "demo")])
    assert "trade_off.csv' already exists; pass --overwrite to replace it" in line
    (tmp_path / "tune").mkdir()
    (tmp_path / "tune" / "trials.csv").write_text("earlier\n")
    line = one_line_error(capsys, 2, ["tune", "--model", str(model_path), "--out", str(tmp_path / "tune")])
    assert "trials.csv' already exists; pass --overwrite" in line
    assert (tmp_path / "tune" / "trials.csv").read_text() == "earlier\n"
    assert sorted(p.name for p in (tmp_path / "tune").iterdir()) == ["trials.csv"]  # no study started


def test_train_with_two_flight_files_gives_one_member_set_per_file(tmp_path, capsys):
    from sb3_hrlpc.demonstrations import record_flights
    from sb3_hrlpc.pilots import HeuristicPilot, NoisyPilot

    first, second, same_pilot = tmp_path / "ann.jsonl", tmp_path / "bob.jsonl", tmp_path / "again.jsonl"
    record_flights(HeuristicPilot("expert"), 1, path=first, seed=0, max_steps=40)
    record_flights(NoisyPilot(HeuristicPilot(), 0.5, name="noisy"), 1, path=second, seed=1, max_steps=40)
    out = tmp_path / "out"
    assert main(["train", *TINY_TRAIN, "--constraints-from", str(first), str(second), "--out", str(out)]) == 0
    names = [m.name for m in HRLPC.load(out / "hrlpc_model.zip").members]
    assert names == ["unconstrained", "demo(expert,top1)", "demo(expert,top2)", "demo(noisy,top1)", "demo(noisy,top2)"]

    # two files of the same pilot: the members are named after the files, so the names stay unique
    record_flights(HeuristicPilot("expert"), 1, path=same_pilot, seed=2, max_steps=40)
    out = tmp_path / "out2"
    assert main(["train", *TINY_TRAIN, "--constraints-from", str(first), str(same_pilot), "--out", str(out)]) == 0
    names = [m.name for m in HRLPC.load(out / "hrlpc_model.zip").members]
    assert names == ["unconstrained", "demo(ann,top1)", "demo(ann,top2)", "demo(again,top1)", "demo(again,top2)"]
