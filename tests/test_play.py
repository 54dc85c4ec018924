import csv
import re
import sys

import numpy as np
import pygame
import pytest

import sb3_hrlpc.shared_control.policy as policy_module
from sb3_hrlpc import MaskableQRDQN
from sb3_hrlpc.cli import main
from sb3_hrlpc.constraints import RuleConstraint, register_rule
from sb3_hrlpc.constraints.demonstration import DemonstrationConstraint
from sb3_hrlpc.demonstrations import read_flights
from sb3_hrlpc.envs import LunarLanderTarget
from sb3_hrlpc.pilots import KeyboardPilot
from sb3_hrlpc.pilots.keyboard import KEY_HELP_LINE, NoDisplayError, check_display
from sb3_hrlpc.shared_control.intent import PriorMeanDecoder
from sb3_hrlpc.shared_control.play import PlaySession, play
from sb3_hrlpc.shared_control.policy import SharedControlPolicy


def no_main_engine(observations):
    return np.tile([True, True, False, True], (len(observations), 1))


register_rule("test_play_no_main_engine", no_main_engine)  # registered: a copilot with it can be saved
NO_MAIN = RuleConstraint(no_main_engine, "no_main_engine")


def press(key):
    pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=key))


def release(key):
    pygame.event.post(pygame.event.Event(pygame.KEYUP, key=key))


@pytest.fixture
def copilot():
    model = MaskableQRDQN(
        "MlpPolicy", LunarLanderTarget(), constraint=NO_MAIN, policy_kwargs={"net_arch": [8], "n_quantiles": 3}
    )
    # arbitration over the member's constraint, so that the constraint's veto is what the tests see
    return SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=PriorMeanDecoder(), arbitration_actions="constraint")


def test_solo_flight_follows_synthetic_arrow_keys_and_logs_the_episode(tmp_path):
    log = tmp_path / "play.csv"
    session = PlaySession(None, pilot=KeyboardPilot(), log_path=log, fps=1000)
    try:
        press(pygame.K_UP)
        row = session.play_episode(seed=3, max_steps=20)
        assert row["steps"] == 20 and row["mode"] == "solo"
        assert all(step["human"] == 2 and step["in_control"] == "human" for step in session.trace)
        release(pygame.K_UP)
        press(pygame.K_LEFT)
        session.play_episode(episode=1, seed=4, max_steps=5)
        assert [s["human"] for s in session.trace][-1] == 1
    finally:
        session.close()
    rows = list(csv.DictReader(open(log)))
    assert [r["episode"] for r in rows] == ["0", "1"] and rows[0]["outcome"] == "stopped"


def test_copilot_overrides_keys_its_constraint_forbids_and_shows_who_is_in_control(tmp_path, copilot):
    session = PlaySession(copilot, pilot=KeyboardPilot(), log_path=tmp_path / "play.csv", fps=1000)
    try:
        press(pygame.K_UP)  # the copilot's member never allows the main engine
        row = session.play_episode(seed=0, max_steps=15)
    finally:
        session.close()
    assert row["mode"] == "shared" and row["overridden_steps"] == 15
    assert all(s["human"] == 2 and s["applied"] != 2 and s["in_control"] == "copilot" for s in session.trace)


def test_escape_ends_the_session(tmp_path):
    session = PlaySession(None, pilot=KeyboardPilot(), log_path=tmp_path / "play.csv", fps=1000)
    try:
        press(pygame.K_ESCAPE)
        row = session.play_episode(seed=0)
    finally:
        session.close()
    assert row["outcome"] == "quit" and row["steps"] <= 1


def test_hrlpc_play_command_runs_headless_and_records_flights(tmp_path, copilot, monkeypatch, capsys):
    path = copilot.save(tmp_path / "copilot.zip")
    log, flights = tmp_path / "log.csv", tmp_path / "flights.jsonl"
    common = ["--episodes", "1", "--max-steps", "10", "--log", str(log)]
    assert main(["play", "--model", str(path), *common, "--record", str(flights)]) == 0
    assert main(["play", "--solo", *common, "--record", str(flights)]) == 0
    rows = list(csv.DictReader(open(log)))
    assert [r["mode"] for r in rows] == ["shared", "solo"]
    assert [f.mode for f in read_flights(flights)] == ["shared", "solo"]
    assert "Flights appended to" in capsys.readouterr().out
    # --episodes 0 flies nothing, writes nothing and says so
    empty = tmp_path / "empty.jsonl"
    assert main(["play", "--solo", "--episodes", "0", "--record", str(empty)]) == 0
    assert not empty.exists() and "nothing written" in capsys.readouterr().out
    # a window closed before the first step flies nothing either: no "Flights appended" for a file never written
    import sb3_hrlpc.shared_control.play as play_module

    quit_row = {"episode": 0, "outcome": "quit", "steps": 0, "return": 0.0}
    monkeypatch.setattr(play_module, "play", lambda *args, **kwargs: [quit_row])
    never = tmp_path / "never.jsonl"
    assert main(["play", "--solo", "--episodes", "2", "--record", str(never), "--log", str(log)]) == 0
    printed = capsys.readouterr().out
    assert "No flight was flown, so nothing was written" in printed and "Flights appended" not in printed
    monkeypatch.undo()
    # without --model the shipped copilot flies; where none is shipped, that is said in one line
    monkeypatch.setattr(SharedControlPolicy, "pretrained", classmethod(lambda cls, **kw: copilot))
    assert main(["play", *common]) == 0
    monkeypatch.undo()
    monkeypatch.setattr(policy_module, "pretrained_copilot_path", lambda: None)
    assert main(["play", *common]) == 2
    assert re.search("no --model given and .*ships no pretrained copilot", capsys.readouterr().err)


def test_play_help_lists_the_keys(capsys):
    assert main(["play", "--help"]) == 0
    text = capsys.readouterr().out
    assert "--record FILE" in text and all(key in text for key in ("UP", "LEFT", "RIGHT", "ESC"))


def test_recorded_keyboard_flights_hold_the_keys_pressed_and_teach_a_constraint(tmp_path):
    flights_path = tmp_path / "me.jsonl"
    session = PlaySession(
        None, pilot=KeyboardPilot(), log_path=tmp_path / "play.csv", fps=1000, record_path=flights_path
    )
    try:
        press(pygame.K_UP)
        session.play_episode(seed=3, max_steps=30)
        release(pygame.K_UP)
        press(pygame.K_RIGHT)
        session.play_episode(episode=1, seed=4, max_steps=30)
    finally:
        session.close()
    flights = read_flights(flights_path)
    assert [f.pilot for f in flights] == ["keyboard", "keyboard"] and [f.seed for f in flights] == [3, 4]
    assert flights[0].actions.tolist() == [2] * 30 and flights[1].actions.tolist() == [3] * 30
    assert flights[0].observations.shape == (30, 9) and flights[0].outcome == "stopped"
    np.testing.assert_allclose(flights[0].observations[:, 8], flights[0].target_x, atol=1e-6)
    learned = DemonstrationConstraint.from_flights(flights, top_k=1, gradient_steps=200)
    assert learned.mask(flights[0].observations[:5])[:, 2].all()  # it learned that this person fires the main engine


def test_copilot_flights_record_the_persons_action_beside_the_applied_one(tmp_path, copilot):
    path = tmp_path / "shared.jsonl"
    play(
        copilot,
        n_episodes=1,
        seed=0,
        log_path=tmp_path / "log.csv",
        pilot=KeyboardPilot(),
        fps=1000,
        max_steps=10,
        record_path=path,
    )
    # no key was held: the person's action is noop, and the copilot may apply anything but the main engine
    (flight,) = read_flights(path)
    assert flight.mode == "shared" and flight.actions.tolist() == [0] * 10 and 2 not in flight.applied


def test_window_shows_a_frame_before_the_first_step_and_the_copilot_is_warmed_up_before_it_opens(
    tmp_path, copilot, monkeypatch
):
    flips, surface_at_first_predict = [], []
    original_flip, original_predict = pygame.display.flip, copilot.predict
    monkeypatch.setattr(pygame.display, "flip", lambda: (flips.append(1), original_flip()))

    def predict(*args, **kwargs):
        if not surface_at_first_predict:
            surface_at_first_predict.append(pygame.display.get_init() and pygame.display.get_surface())
        return original_predict(*args, **kwargs)

    monkeypatch.setattr(copilot, "predict", predict)
    pygame.display.quit()
    session = PlaySession(copilot, pilot=KeyboardPilot(), log_path=tmp_path / "play.csv", fps=1000)
    try:
        assert not surface_at_first_predict[0]  # the first (slow) predict ran before any window existed
        assert len(flips) == 1  # the window is drawn as soon as it opens
        session.play_episode(seed=0, max_steps=2)
        assert len(flips) == 1 + 1 + 2  # the reset frame, then one per step
    finally:
        session.close()


def test_the_status_bar_shows_the_keys():
    lines = [text for text, _ in PlaySession._status(0.1, 0, 0.0, "solo", None)]
    assert KEY_HELP_LINE in lines and "UP" in KEY_HELP_LINE and "ESC" in KEY_HELP_LINE


def test_no_display_is_a_clear_error_instead_of_an_invisible_game(tmp_path, monkeypatch):
    for name in ("SDL_VIDEODRIVER", "DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    with pytest.raises(NoDisplayError, match="DISPLAY nor WAYLAND_DISPLAY"):
        PlaySession(None, pilot=KeyboardPilot(), log_path=tmp_path / "play.csv")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")  # a deliberate headless driver is accepted
    check_display()


def test_hrlpc_play_without_a_display_says_so_in_one_line(monkeypatch, capsys):
    for name in ("SDL_VIDEODRIVER", "DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    assert main(["play", "--solo", "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hrlpc play: No display to open the game window on")


def test_a_copilot_with_a_trust_learns_each_played_episodes_outcome(tmp_path):
    from sb3_hrlpc.shared_control import OutcomeTrust

    model = MaskableQRDQN(
        "MlpPolicy", LunarLanderTarget(), constraint=NO_MAIN, policy_kwargs={"net_arch": [8], "n_quantiles": 3}
    )
    copilot = SharedControlPolicy(model, alpha=0.0, beta=0.0, intent=PriorMeanDecoder(), trust=OutcomeTrust())
    session = PlaySession(copilot, pilot=KeyboardPilot(), log_path=tmp_path / "play.csv", fps=1000)
    try:
        stopped = session.play_episode(seed=0, max_steps=5)  # cut short: no outcome to learn from
        assert stopped["outcome"] == "stopped" and not copilot.trust.cautious[0]
        row = session.play_episode(seed=0)  # no key pressed, every action kept: the lander falls
    finally:
        session.close()
    assert row["outcome"] != "landed" and copilot.trust.cautious[0]


def test_hrlpc_play_saves_only_a_decoder_that_learned_and_says_what_it_still_needs(tmp_path, copilot, capsys):
    path = copilot.save(tmp_path / "copilot.zip")
    saved = tmp_path / "learned.decoder.zip"
    common = ["--model", str(path), "--episodes", "1", "--max-steps", "10", "--log", str(tmp_path / "log.csv")]
    assert main(["play", *common, "--save-decoder", str(saved)]) == 2  # the copilot's decoder learns nothing
    assert "--save-decoder saves what the copilot's decoder learned" in capsys.readouterr().err
    assert main(["play", *common, "--decoder", "adaptive", "--save-decoder", str(saved)]) == 0
    assert (
        "No decoder saved: No model is learned for environment 0 yet: it needs 10 landings on the pad (it has 0)"
        in (capsys.readouterr().out)
    )
    assert not saved.exists()
