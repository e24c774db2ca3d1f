"""ROS conventions: the launch file and the parameters file (config/biped_planner.params.yaml).

`launch` is not on PyPI, so the launch file is checked by parsing it; the parameters file is checked against the
parameter table (exactly its names, with its defaults) and by starting the node with `--params-file`."""

from __future__ import annotations

import ast
import subprocess
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "launch" / "biped_planner.launch.py"
PARAMS = ROOT / "config" / "biped_planner.params.yaml"
# Non-default values the node must read back from a parameters file (and a start-up without a solve).
CHANGED = {"frame_id": "odom", "num_steps": 3, "sample_rate_hz": 50.0, "weight": 0.3, "profile": "paper",
           "trajectory_accelerations": False, "library_dir": "none", "warm_up": False}


def _file_parameters() -> dict:
    data = yaml.safe_load(PARAMS.read_text())
    assert list(data) == ["biped_planner"], "the file is for the node named biped_planner"
    return data["biped_planner"]["ros__parameters"]


def _constant(tree: ast.Module, name: str) -> str:
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == name for t in node.targets):
            return ast.literal_eval(node.value)
    raise AssertionError(f"{LAUNCH.name} defines no {name}")


def test_launch_file_parses_and_starts_the_node_with_the_parameters_file() -> None:
    tree = ast.parse(LAUNCH.read_text(), str(LAUNCH))
    assert any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description" for n in tree.body)
    imports = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert {"launch", "launch_ros.actions"} <= imports
    assert _constant(tree, "PARAMS_FILE") == PARAMS.name
    assert _constant(tree, "PACKAGE") == "biped_planner"
    executable = _constant(tree, "EXECUTABLE")
    setup = (ROOT / "setup.py").read_text()
    assert f'"{executable} = ' in setup, "the launch file's executable is a console script of setup.py"
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "Node"]
    assert len(calls) == 1
    keywords = {k.arg for k in calls[0].keywords}
    assert {"package", "executable", "name", "parameters"} <= keywords


def test_setup_installs_the_launch_and_parameters_files() -> None:
    setup = (ROOT / "setup.py").read_text()
    assert 'glob("launch/*.launch.py")' in setup and 'glob("config/*.params.yaml")' in setup
    assert sorted(ROOT.glob("launch/*.launch.py")) == [LAUNCH]
    assert sorted(ROOT.glob("config/*.params.yaml")) == [PARAMS]


def test_parameters_file_lists_exactly_the_declared_parameters_with_their_defaults() -> None:
    pytest.importorskip("rclpy")
    from biped_planner.core.config import load_planner
    from biped_planner.ros.params import PLANNER_YAML, specs

    table = {s.name: s.default for s in (PLANNER_YAML, *specs(load_planner()))}
    given = _file_parameters()
    assert set(given) == set(table), (f"missing {sorted(set(table) - set(given))}, "
                                      f"unknown {sorted(set(given) - set(table))}")
    for name, default in table.items():
        assert given[name] == default and type(given[name]) is type(default), (name, given[name], default)
    for line in PARAMS.read_text().splitlines():  # each parameter with its unit / choices as a comment
        if line.startswith("    ") and ":" in line:
            assert "#" in line, f"no comment: {line.strip()}"


@pytest.mark.ros
def test_node_reads_its_parameters_from_a_params_file(tmp_path: Path) -> None:
    rclpy = pytest.importorskip("rclpy")
    from rcl_interfaces.srv import GetParameters, ListParameters
    from rclpy.parameter import parameter_value_to_python

    from tests.ros_helpers import NODE_EXE, call, isolated_ros_env, stop_node

    values = {**_file_parameters(), **CHANGED, "bag_dir": str(tmp_path / "bags")}
    params_file = tmp_path / "params.yaml"
    params_file.write_text(yaml.safe_dump({"biped_planner": {"ros__parameters": values}}))
    log_path = tmp_path / "node.log"
    with open(log_path, "w") as log:
        proc = subprocess.Popen([NODE_EXE, "--ros-args", "--params-file", str(params_file)], stdout=log,
                                stderr=subprocess.STDOUT, env=isolated_ros_env())
    rclpy.init()
    node = rclpy.create_node("test_params_file")
    try:
        get = node.create_client(GetParameters, "/biped_planner/get_parameters")
        listed = node.create_client(ListParameters, "/biped_planner/list_parameters")
        assert get.wait_for_service(timeout_sec=60), log_path.read_text()
        assert listed.wait_for_service(timeout_sec=10)
        names = set(call(node, listed, ListParameters.Request(), timeout=10).result.names)
        assert names - {"use_sim_time", "start_type_description_service"} == set(values)
        got = call(node, get, GetParameters.Request(names=list(values)), timeout=10).values
        read = dict(zip(values, (parameter_value_to_python(v) for v in got)))
        for name, value in values.items():
            assert read[name] == value, (name, read[name], value)
    finally:
        node.destroy_node()
        rclpy.shutdown()
        stop_node(proc)
