"""Planner processes (core.pool.PlannerProcesses, a walk's transient steps side by side) end with the process that
started them, also when it is killed outright and cannot shut its pool down."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PARENT = """
import time
from biped_planner.core.pool import PlannerProcesses
from tests.test_pool_parent import pid_of_planner_process
pool = PlannerProcesses(workers=1)
print(pool.submit(pid_of_planner_process, None).result(), flush=True)
time.sleep(120)
"""


def pid_of_planner_process(planner, job, cancel, report) -> int:
    return os.getpid()


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().split(")")[-1].split()[0] == "Z")


def test_planner_processes_exit_when_their_parent_is_killed():
    parent = subprocess.Popen([sys.executable, "-c", PARENT], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        child = int(parent.stdout.readline())
        assert alive(child)
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 15.0
        while alive(child) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not alive(child), f"planner process {child} outlived its killed parent"
    finally:
        parent.kill()
