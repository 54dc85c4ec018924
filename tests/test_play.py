import csv

import numpy as np
import pygame
import pytest

from sb3_hrlpc import MaskableQRDQN
from sb3_hrlpc.cli import main
from sb3_hrlpc.constraints import RuleConstraint
from sb3_hrlpc.envs import LunarLanderTarget
from sb3_hrlpc.pilots import KeyboardPilot
from sb3_hrlpc.shared_control.intent import PriorMeanDecoder
from sb3_hrlpc.shared_control.play import PlaySession
from sb3_hrlpc.shared_control.policy import SharedControlPolicy

NO_MAIN = RuleConstraint(lambda o: np.tile([True, True, False, True], (len(o), 1)), "no_main_engine")


def press(key):
    pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=key))


def release(key):
    pygame.event.post(pygame.event.Event(pygame.KEYUP, key=key))


@pytest.fixture
def copilot():
    model = MaskableQRDQN(
        "MlpPolicy", LunarLanderTarget(), constraint=NO_MAIN, policy_kwargs={"net_arch": [8], "n_quantiles": 3}
    )
    return SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=PriorMeanDecoder())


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


def test_hrlpc_play_command_runs_headless(tmp_path, copilot):
    path = tmp_path / "copilot.pkl"
    copilot.save(path)
    log = tmp_path / "log.csv"
    assert main(["play", "--model", str(path), "--episodes", "1", "--max-steps", "10", "--log", str(log)]) == 0
    assert main(["play", "--solo", "--episodes", "1", "--max-steps", "10", "--log", str(log)]) == 0
    rows = list(csv.DictReader(open(log)))
    assert [r["mode"] for r in rows] == ["shared", "solo"]
    assert main(["play", "--episodes", "1"]) == 2  # neither --model nor --solo
