import pytest

from sb3_hrlpc.cli import build_parser, main


@pytest.mark.parametrize("command", ["demo", "train", "train-decoder", "evaluate", "tune", "play"])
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
    for name in ("pilots.csv", "hrlpc_model.zip", "copilot.pkl", "shared_control.csv", "shared_control.png"):
        assert (out / name).exists(), name
        assert name in printed
    assert any((out / "tensorboard").rglob("events.out.tfevents.*"))
    assert "Mean over volunteers" in printed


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
