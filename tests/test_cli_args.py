"""Client argument checks (biped_planner/ros/cli_args.py): every numeric option of `call` and `replay` answers a
negative, a NaN, an overflow and a non-number with one line on stderr and exit status 2, before any ROS work."""

from __future__ import annotations

import subprocess

import pytest

from tests.ros_helpers import CLI_EXE, isolated_ros_env

pytest.importorskip("rclpy")
from biped_planner_interfaces.action import PlanGait  # noqa: E402

from biped_planner.cli import build_parser  # noqa: E402
from biped_planner.ros import cli_args  # noqa: E402

CALL = ["call", "--gait", "two_phase", "--speed", "0.5", "--step-length", "0.4"]
REPLAY = ["replay", "some_bag"]
# option -> the overflow for its type (floats: past float64; uint32: 2**32; counts: past int32)
NUMERIC = {
    "call": {"--speed": "1e400", "--step-length": "1e400", "--weight": "1e400", "--clearance": "1e400",
             "--num-steps": str(2**32), "--sample-rate": "1e400", "--seed": str(2**32), "--wait": "1e400",
             "--timeout": "1e400"},
    "replay": {"--rate": "1e400", "--wait-for-subscribers": "1e400", "--subscribers": str(2**31),
               "--fast-window": str(2**31), "--ack-timeout": "1e400", "--linger": "1e400"},
}
CASES = [(cmd, option, label, value) for cmd, options in NUMERIC.items() for option, overflow in options.items()
         for label, value in (("negative", "-5"), ("nan", "nan"), ("overflow", overflow), ("non-number", "abc"))]


def _parse(argv: list[str], capsys) -> tuple[int | None, list[str]]:
    """Parse only (nothing runs): the exit status (None: accepted) and the lines on stderr."""
    try:
        build_parser().parse_args(argv)
        code = None
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err.splitlines()


@pytest.mark.parametrize(("command", "option", "label", "value"), CASES,
                         ids=[f"{c}{o}={label}" for c, o, label, _ in CASES])
def test_a_bad_number_is_one_line_and_exit_2(capsys, command, option, label, value):
    base = CALL if command == "call" else REPLAY
    code, lines = _parse([*base, f"{option}={value}"], capsys)
    assert code == 2, (option, value)
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"biped-planner {command}: error: argument {option}:") and repr(value) in lines[0]


@pytest.mark.parametrize(("argv", "field", "expected"), [
    ([*CALL, "--seed", "4294967295"], "seed", 4294967295),  # uint32's largest
    ([*CALL, "--num-steps", "0"], "num_steps", 0),
    ([*CALL, "--weight", "1"], "weight", 1.0),
    ([*CALL, "--clearance", "0"], "clearance", 0.0),
    ([*CALL, "--wait", "0"], "wait", 0.0),
    ([*REPLAY, "--rate", "0.25"], "rate", 0.25),
    ([*REPLAY, "--ack-timeout", "0"], "ack_timeout", 0.0),
])
def test_good_values_pass_with_their_type(capsys, argv, field, expected):
    args = build_parser().parse_args(argv)
    assert getattr(args, field) == expected and type(getattr(args, field)) is type(expected)


@pytest.mark.parametrize("argv", [
    [*CALL[:4], "0", *CALL[5:]],  # speed > 0
    [*CALL, "--step-length", "0"],  # step_length > 0
    [*CALL, "--weight", "1.5"],  # w in [0, 1]
    [*CALL, "--seed", "1.5"],
    [*CALL, "--speed", "inf"],
    [*REPLAY, "--rate", "0"],
    [*REPLAY, "--subscribers", "0"],
    [*REPLAY, "--rate", "2", "--fast"],  # a pace or none, not both
])
def test_out_of_range_values_are_refused_in_one_line(capsys, argv):
    code, lines = _parse(argv, capsys)
    assert code == 2 and len(lines) == 1, lines


def test_the_issues_command_lines_answer_in_one_line_without_a_traceback():
    for option in ("--seed", "--num-steps"):
        res = subprocess.run([CLI_EXE, *CALL, option, "-3", "--wait", "1"], env=isolated_ros_env(),
                             capture_output=True, text=True, timeout=60)
        assert res.returncode == 2, res.stderr
        assert res.stderr.splitlines() == [
            f"biped-planner call: error: argument {option}: expected a uint32 in [0, 4294967295], got '-3'"]


def test_field_checks_follow_the_interface_types():
    seed = cli_args.for_field(PlanGait.Goal, "seed")
    assert seed("0") == 0 and seed("4294967295") == 4294967295
    for bad in ("-1", "4294967296", "1e3", "0x10", ""):
        with pytest.raises(Exception, match="uint32"):
            seed(bad)
    int8 = cli_args.for_field(type("M", (), {"get_fields_and_field_types": staticmethod(lambda: {"v": "int8"})}),
                              "v")
    assert int8("-128") == -128
    with pytest.raises(Exception, match=r"\[-128, 127\]"):
        int8("128")
    f32 = cli_args.for_field(type("M", (), {"get_fields_and_field_types": staticmethod(lambda: {"v": "float"})}), "v")
    assert f32("3e38") == 3e38
    with pytest.raises(Exception, match="float"):
        f32("4e38")  # finite as a float64, not as a float32
    with pytest.raises(TypeError, match="not a numeric field"):
        cli_args.for_field(PlanGait.Goal, "gait_type")
