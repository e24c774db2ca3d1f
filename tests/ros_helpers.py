"""Helpers for tests with real nodes over real DDS (loopback only, isolated ROS domain)."""

from __future__ import annotations

import os
import random
import shutil
import subprocess
import sys
import time
from pathlib import Path

VENV_BIN = Path(sys.executable).parent
NODE_EXE = shutil.which("biped_planner_node", path=str(VENV_BIN)) or "biped_planner_node"
CLI_EXE = shutil.which("biped-planner", path=str(VENV_BIN)) or "biped-planner"


def isolated_ros_env() -> dict[str, str]:
    """A ROS domain of its own for this test session, DDS on loopback."""
    if "BIPED_TEST_DOMAIN" not in os.environ:
        # one domain per pytest-xdist worker (gw0, gw1, ...), offset at random so parallel runs do not meet
        worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
        base = random.randint(30, 100)
        os.environ["BIPED_TEST_DOMAIN"] = str(base + 2 * int(worker.lstrip("gw") or 0))
    os.environ["ROS_DOMAIN_ID"] = os.environ["BIPED_TEST_DOMAIN"]
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return dict(os.environ)


def start_node(bag_dir: Path, log_path: Path, *params: str, namespace: str = "") -> subprocess.Popen:
    """Start biped_planner_node through its console entry point, in its own process."""
    args = [NODE_EXE, "--ros-args", "-p", f"bag_dir:={bag_dir}", "-p", "warm_up:=false"]
    if namespace:
        args += ["-r", f"__ns:={namespace}"]
    if not any(p.startswith("library_dir:=") for p in params):
        params = (*params, "library_dir:=none")  # plain solves, unless a test asks for a library
    for p in params:
        args += ["-p", p]
    log = open(log_path, "w")  # noqa: SIM115 (closed with the process)
    return subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, env=isolated_ros_env())


def stop_node(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def spin_until(node, predicate, timeout: float) -> bool:
    import rclpy

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
        if predicate():
            return True
    return False


def call(node, client, request, timeout: float = 300.0):
    import rclpy

    future = client.call_async(request)
    rclpy.spin_until_future_complete(node, future, timeout_sec=timeout)
    assert future.done(), "service call timed out"
    return future.result()


def fast_planner_yaml(folder: Path, intervals_per_phase: int = 4) -> Path:
    """A planner.yaml for node tests where physics is not the point: a coarse mesh, no refinement, an open gate.

    The verification gate is the core's business (tests/test_planner.py); here it would refuse every coarse plan.
    """
    import yaml

    from biped_planner.core.config import default_config_dir

    d = yaml.safe_load((default_config_dir() / "planner.yaml").read_text())
    d["transcription"]["intervals_per_phase"] = intervals_per_phase
    d.setdefault("mesh_refinement", {})["max_rounds"] = 0
    for key in list(d.get("verification", {})):
        if key not in ("dense_samples_per_interval", "dense_max_spacing_s"):
            d["verification"][key] = 1e9
    path = Path(folder) / "planner_fast.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path
