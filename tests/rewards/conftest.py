"""Fixtures of the reward-safety tests.

The reference rollout (one physics compile) is produced once per session into a temporary directory;
every dry run of the session reuses it. Helpers reach the tests through fixtures (test modules import
nothing from tests/).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import pytest

from shared.rewards.child_process import process_group_members
from shared.rewards.limits import TRAJECTORY_DIR_ENV, CheckLimits

HEAD = "def compute_reward(obs, action, prev_action, dt, metrics):\n"


@pytest.fixture(scope="session")
def trajectory_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("reward-trajectories")


@pytest.fixture(scope="session")
def limits(trajectory_dir: Path) -> CheckLimits:
    return CheckLimits(trajectory_dir=trajectory_dir)


@pytest.fixture()
def trajectory_env(trajectory_dir: Path, monkeypatch) -> Path:
    """Point CheckLimits' default (used by the CLI) at the session's rollout directory."""
    monkeypatch.setenv(TRAJECTORY_DIR_ENV, str(trajectory_dir))
    return trajectory_dir


@pytest.fixture(scope="session")
def reward_source() -> Callable[[str], str]:
    """`reward_source(body)`: a program whose compute_reward has `body` (indented by the caller)."""
    return lambda body: HEAD + body


@pytest.fixture(scope="session")
def assert_no_process_left() -> Callable[[dict], None]:
    """Given a report's details["child"], assert the child and its whole process group are gone."""

    def check(child: dict) -> None:
        pids = [child["pid"]]
        if "trajectory_child" in child:
            pids.append(child["trajectory_child"]["pid"])
        for pid in pids:
            assert not os.path.exists(f"/proc/{pid}"), f"child {pid} is still running (or unreaped)"
            assert process_group_members(pid) == [], f"process group {pid} still has members"

    return check
