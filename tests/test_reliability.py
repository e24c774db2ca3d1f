"""Reliability through the real node over DDS: hostile input, solver faults, concurrency, recording faults,
a long run. Bounded in count and time; loopback only. Figures are printed (run with -s to see them)."""

from __future__ import annotations

import math
import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.ros_helpers import call, fast_planner_yaml, isolated_ros_env, spin_until, start_node, stop_node

pytestmark = [pytest.mark.ros, pytest.mark.slow]
rclpy = pytest.importorskip("rclpy")
hypothesis = pytest.importorskip("hypothesis")
from biped_planner_interfaces.msg import PlanningErrorCode  # noqa: E402
from biped_planner_interfaces.srv import PlanGait  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from rcl_interfaces.srv import GetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from biped_planner.core.config import load_planner  # noqa: E402

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
PAPER = {"speed": 0.5119, "step_length": 0.4095}
PARAMS = load_planner()
GAITS = ("two_phase", "three_phase")


class Rig:
    """A node in its own process plus a client node in this one."""

    def __init__(self, tmp: Path, name: str, *params: str, env: dict | None = None) -> None:
        self.bag_dir = tmp / f"{name}_bags"
        self.bag_dir.mkdir(parents=True, exist_ok=True)
        self.log = tmp / f"{name}.log"
        if env:
            os.environ.update(env)
        self.ns = f"/{name}"  # every rig in its own namespace: nodes of other tests never answer
        try:
            self.proc = start_node(self.bag_dir, self.log, *params, namespace=self.ns)
        finally:
            for k in env or {}:
                os.environ.pop(k, None)
        self.node = rclpy.create_node(f"test_{name}")
        self.client = self.node.create_client(PlanGait, f"{self.ns}/biped_planner/plan_gait")
        assert self.client.wait_for_service(timeout_sec=30), self.log.read_text()
        self.published: list = []
        self.node.create_subscription(JointTrajectory, f"{self.ns}/biped_planner/joint_trajectory",
                                      self.published.append, LATCHED)

    def plan(self, timeout: float = 300.0, **fields):
        return call(self.node, self.client, PlanGait.Request(**fields), timeout)

    def bags(self) -> list[str]:
        return sorted(p.name for p in self.bag_dir.iterdir()) if self.bag_dir.is_dir() else []

    def close(self) -> None:
        self.node.destroy_node()
        stop_node(self.proc)


@pytest.fixture(scope="module")
def ros():
    isolated_ros_env()
    rclpy.init()
    yield
    rclpy.shutdown()


@pytest.fixture(scope="module")
def main_rig(ros, tmp_path_factory):
    rig = Rig(tmp_path_factory.mktemp("rel"), "main")
    ref = rig.plan(gait_type="two_phase", **PAPER)
    assert ref.success, ref.message
    spin_until(rig.node, lambda: bool(rig.published), 10)
    rig.reference = ref
    yield rig
    rig.close()


# --- bad input, through the real service -------------------------------------------------------------
NASTY_FLOATS = [math.nan, math.inf, -math.inf, -0.0, 0.0, 1e308, 3.5e38, -1.0, -1e-300, 5e-324]
BAD_GAITS = ["", "x" * 10_000, "twö_phase", "\x00two_phase", "two\x00_phase", "TWO_PHASE", "two_phase ", "🦿",
             "three-phase", "two_phase\nthree_phase"]


def expected_code(r: PlanGait.Request) -> int:
    """Independent oracle: which code a request deserves (ROS strings end at the first NUL on the wire)."""
    malformed, unreachable = False, False

    def positive(v, rng):
        nonlocal malformed, unreachable
        if not math.isfinite(v) or v <= 0:
            malformed = True
        elif not rng[0] <= v <= rng[1]:
            unreachable = True

    if r.gait_type.split("\x00")[0] not in GAITS:
        malformed = True
    positive(r.speed, PARAMS.reachable_speed_m_s)
    positive(r.step_length, PARAMS.reachable_step_length_m)
    if all(math.isfinite(v) and v > 0 for v in (r.speed, r.step_length)):
        lo, hi = PARAMS.reachable_step_period_s
        if not lo <= r.step_length / r.speed <= hi:
            unreachable = True
        # The measured region: per step length a span of speeds, linear between the measured step lengths.
        rows = PARAMS.region(r.gait_type.split("\x00")[0])  # the default profile's (the fuzz sets none)
        if rows:
            steps = [row[0] for row in rows]
            if not steps[0] <= r.step_length <= steps[-1]:
                unreachable = True
            else:
                slow = float(np.interp(r.step_length, steps, [row[1] for row in rows]))
                fast = float(np.interp(r.step_length, steps, [row[2] for row in rows]))
                if not slow - 1e-9 <= r.speed <= fast + 1e-9:
                    unreachable = True
    if r.use_weight and not (math.isfinite(r.weight) and 0 <= r.weight <= 1):
        malformed = True
    if r.clearance != 0:
        if not math.isfinite(r.clearance) or r.clearance < 0:
            malformed = True
        elif r.clearance > PARAMS.reachable_clearance_height_m[1]:
            unreachable = True
    if r.sample_rate != 0 and not (math.isfinite(r.sample_rate) and 0 < r.sample_rate <= 1000):
        malformed = True
    if r.num_steps > 50:
        malformed = True
    if r.initial_guess.split("\x00")[0] not in ("", "default", "random"):
        malformed = True
    if malformed:
        return PlanningErrorCode.INVALID_REQUEST
    return PlanningErrorCode.UNREACHABLE if unreachable else PlanningErrorCode.SUCCESS


def _floats(good_lo: float, good_hi: float):
    return st.one_of(st.sampled_from(NASTY_FLOATS), st.floats(good_lo, good_hi),
                     st.sampled_from([good_lo * 0.999, good_hi * 1.001]), st.floats(allow_nan=True))


@st.composite
def hostile_requests(draw):
    fields = {
        "gait_type": draw(st.one_of(st.sampled_from(GAITS), st.sampled_from(BAD_GAITS), st.text(max_size=30))),
        "speed": draw(_floats(*PARAMS.reachable_speed_m_s)),
        "step_length": draw(_floats(*PARAMS.reachable_step_length_m)),
        "use_weight": draw(st.booleans()), "weight": draw(_floats(0.0, 1.0)),
        "clearance": draw(st.one_of(st.just(0.0), _floats(*PARAMS.reachable_clearance_height_m))),
        "num_steps": draw(st.sampled_from([0, 1, 2, 50, 51, 2**32 - 1])),
        "sample_rate": draw(st.one_of(st.just(0.0), _floats(1.0, 1000.0))),
        "initial_guess": draw(st.sampled_from(["", "default", "random", "bogus", "\x00random"])),
        "seed": draw(st.sampled_from([0, 7, 2**32 - 1])),
    }
    # Poison one field for sure, so that no example starts a solve.
    poison = draw(st.sampled_from(["gait_type", "speed", "step_length", "weight", "sample_rate", "num_steps"]))
    if poison == "gait_type":
        fields["gait_type"] = draw(st.sampled_from(BAD_GAITS[:1] + BAD_GAITS[2:]))
    elif poison in ("speed", "step_length"):
        fields[poison] = draw(st.sampled_from(NASTY_FLOATS[:3] + [-0.0, 0.0, 1e308, 3.5e38, -1.0]))
    elif poison == "weight":
        fields["use_weight"], fields["weight"] = True, draw(st.sampled_from([math.nan, math.inf, -0.5, 1.0001, 1e308]))
    elif poison == "sample_rate":
        fields["sample_rate"] = draw(st.sampled_from([math.nan, -math.inf, -1.0, 1e308, 3.5e38]))
    else:
        fields["num_steps"] = draw(st.sampled_from([51, 2**32 - 1]))
    return PlanGait.Request(**fields)


def test_fuzzed_requests_get_their_code_and_publish_nothing(main_rig):
    rig = main_rig
    bags_before = rig.bags()
    published_before = len(rig.published)
    seen = {"n": 0, "max_s": 0.0}

    @settings(max_examples=500, deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
    @given(hostile_requests())
    def check(request):
        t0 = time.monotonic()
        r = call(rig.node, rig.client, request, timeout=10.0)
        seen["max_s"] = max(seen["max_s"], time.monotonic() - t0)
        seen["n"] += 1
        want = expected_code(request)
        assert want != PlanningErrorCode.SUCCESS
        assert not r.success and r.error_code.val == want, (request, r.message)
        assert r.message and not r.trajectory.points and r.bag_path == ""

    check()
    print(f"\nfuzz: {seen['n']} hostile requests answered, slowest answer {seen['max_s'] * 1e3:.1f} ms")
    assert seen["n"] >= 500
    spin_until(rig.node, lambda: len(rig.published) > published_before, 0.5)
    assert len(rig.published) == published_before
    assert rig.bags() == bags_before
    good = rig.plan(gait_type="two_phase", **PAPER)
    assert good.success and good.metrics.energy == pytest.approx(rig.reference.metrics.energy, rel=1e-9)


# --- solver faults -----------------------------------------------------------------------------------
def test_infeasible_request_fails_cleanly_and_keeps_the_latched_plan(main_rig):
    rig = main_rig
    bags_before = rig.bags()
    latched_before = rig.published[-1]
    # 0.35 m passes validation (the ranges are coarse) but is more than this leg can lift both toe and heel.
    r = rig.plan(gait_type="two_phase", clearance=0.35, timeout=300, **PAPER)
    assert not r.success
    assert r.error_code.val in (PlanningErrorCode.SOLVER_FAILED, PlanningErrorCode.TIMEOUT), r.message
    assert "solver did not converge" in r.message
    assert rig.bags() == bags_before
    assert rig.published[-1] == latched_before


def test_failing_and_succeeding_solves_back_to_back_leak_no_state(main_rig):
    rig = main_rig
    energies = []
    for fields in ({"gait_type": "two_phase", "speed": math.nan, "step_length": 0.4},
                   {"gait_type": "two_phase", **PAPER},
                   {"gait_type": "two_phase", "clearance": 0.35, **PAPER},
                   {"gait_type": "two_phase", **PAPER},
                   {"gait_type": "walk", **PAPER},
                   {"gait_type": "two_phase", **PAPER}):
        r = rig.plan(**fields)
        if r.success:
            energies.append(r.metrics.energy)
    assert len(energies) == 3
    assert max(energies) - min(energies) < 1e-9 * energies[0]


def test_iteration_and_time_limits_map_to_error_codes(ros, tmp_path):
    limited = Rig(tmp_path, "iter", "max_iterations:=1")
    try:
        r = limited.plan(gait_type="two_phase", **PAPER)
        assert not r.success and r.error_code.val == PlanningErrorCode.SOLVER_FAILED
        assert "Maximum_Iterations_Exceeded" in r.message
        assert limited.bags() == [] and not limited.published
    finally:
        limited.close()
    limit = 0.5
    timed = Rig(tmp_path, "time", f"max_solve_time_s:={limit}")
    try:
        r = timed.plan(gait_type="three_phase", **PAPER)
        assert not r.success and r.error_code.val == PlanningErrorCode.TIMEOUT, r.message
        solve_s = float(r.message.split("iterations (")[1].split(" s)")[0])
        iterations = int(r.message.split("after ")[1].split(" iterations")[0])
        per_iteration = solve_s / max(iterations, 1)
        print(f"\ntime limit {limit} s: stopped after {solve_s:.3f} s ({iterations} iterations, "
              f"{per_iteration * 1e3:.0f} ms each)")
        assert solve_s <= limit + 2 * per_iteration + 0.05
        assert timed.bags() == [] and not timed.published
        ok = timed.plan(gait_type="two_phase", speed=math.inf, step_length=0.4)
        assert ok.error_code.val == PlanningErrorCode.INVALID_REQUEST  # still serving
    finally:
        timed.close()


# --- concurrency and responsiveness ------------------------------------------------------------------
def test_five_clients_at_once_and_responsiveness_during_a_long_solve(main_rig):
    rig = main_rig
    # The parameter client is matched and used once before the solve: its first call's discovery (up to a second
    # on a loaded machine) is not the node's responsiveness.
    params = rig.node.create_client(GetParameters, f"{rig.ns}/biped_planner/get_parameters")
    assert params.wait_for_service(timeout_sec=5)
    call(rig.node, params, GetParameters.Request(names=["sample_rate_hz"]), timeout=5)
    futures = [rig.client.call_async(PlanGait.Request(gait_type="three_phase", **PAPER)) for _ in range(5)]
    t0 = time.monotonic()
    # While the solve runs: a parameter read and another plan call must answer quickly.
    time.sleep(0.3)
    t_p = time.monotonic()
    pr = call(rig.node, params, GetParameters.Request(names=["sample_rate_hz", "bag_dir"]), timeout=5)
    param_ms = (time.monotonic() - t_p) * 1e3
    t_c = time.monotonic()
    busy = call(rig.node, rig.client, PlanGait.Request(gait_type="two_phase", **PAPER), timeout=5)
    call_ms = (time.monotonic() - t_c) * 1e3
    solving_during_reads = not all(f.done() for f in futures)
    assert spin_until(rig.node, lambda: all(f.done() for f in futures), 300)
    answers = [f.result() for f in futures]
    print(f"\nduring a solve: parameter read {param_ms:.1f} ms, plan call answered {call_ms:.1f} ms "
          f"({'BUSY' if busy.error_code.val == PlanningErrorCode.BUSY else busy.error_code.val}); "
          f"5 simultaneous calls: {sum(a.success for a in answers)} served, "
          f"{sum(a.error_code.val == PlanningErrorCode.BUSY for a in answers)} BUSY, in {time.monotonic() - t0:.1f} s")
    assert pr.values[0].double_value == 100.0
    assert busy.error_code.val == PlanningErrorCode.BUSY
    assert solving_during_reads, "the solve ended before the reads: they measured an idle node"
    assert param_ms < 100 and call_ms < 100
    assert len(answers) == 5
    assert sum(a.success for a in answers) == 1
    assert all(a.success or a.error_code.val == PlanningErrorCode.BUSY for a in answers)
    served = next(a for a in answers if a.success)
    assert served.metrics.solver_status == "Solve_Succeeded" and served.metrics.max_constraint_violation < 1e-6
    assert served.metrics.transition_margin > 0.01


# --- recording faults --------------------------------------------------------------------------------
def _bag_is_intact(bag: Path) -> None:
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        n = sum(1 for _ in reader.messages())
    with open(next(bag.glob("*.mcap")), "rb") as f:
        assert sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages()) == n > 0


def test_sigkill_while_writing_a_bag_loses_nothing_completed(ros, tmp_path):
    rig = Rig(tmp_path, "kill", f"planner_yaml:={fast_planner_yaml(tmp_path)}",
              env={"BIPED_PLANNER_TEST_BAG_WRITE_DELAY_S": "0.02"})
    try:
        first = rig.plan(gait_type="two_phase", **PAPER)
        assert first.success, first.message
        future = rig.client.call_async(PlanGait.Request(gait_type="two_phase", **PAPER))
        assert spin_until(rig.node, lambda: any(n.startswith(".partial-") for n in rig.bags()), 120)
        time.sleep(0.3)
        os.kill(rig.proc.pid, signal.SIGKILL)
        rig.proc.wait(timeout=10)
        assert not future.done() or not future.result().success
    finally:
        rig.close()
    finals = [p for p in rig.bag_dir.iterdir() if not p.name.startswith(".partial-")]
    assert [p.name for p in finals] == [Path(first.bag_path).name]
    _bag_is_intact(finals[0])
    # The interrupted bag never got a final name; readers refuse the partial file with a clear message.
    partial = next(p for p in rig.bag_dir.iterdir() if p.name.startswith(".partial-"))
    res = subprocess.run([str(Path(sys.executable).parent / "biped-planner"), "replay", str(partial)],
                         env=isolated_ros_env(), capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "Traceback" not in res.stderr


def test_unwritable_and_full_bag_folders_answer_recording_failed(ros, tmp_path):
    rig = Rig(tmp_path, "rec", f"planner_yaml:={fast_planner_yaml(tmp_path)}")
    small = tmp_path / "small"
    small.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=48k", "tmpfs", str(small)],
                             capture_output=True).returncode == 0
    try:
        ok = rig.plan(gait_type="two_phase", **PAPER)
        assert ok.success
        earlier = Path(ok.bag_path)
        spin_until(rig.node, lambda: bool(rig.published), 5)
        latched = rig.published[-1]
        setter = AsyncParameterClient(rig.node, f"{rig.ns}/biped_planner")
        assert setter.wait_for_services(timeout_sec=5)
        blocker = tmp_path / "a_file"
        blocker.write_text("not a folder")
        # A folder that cannot be written is refused when the parameter is set, not at the next plan.
        refused = setter.set_parameters([Parameter("bag_dir", value=str(blocker / "bags"))])
        assert spin_until(rig.node, refused.done, 5) and not refused.result().results[0].successful
        assert "not a folder" in refused.result().results[0].reason
        # A folder that breaks after it was accepted (replaced by a file), or a full disk, fails the plan.
        broken = tmp_path / "broken_later"
        broken.mkdir()
        targets = [("folder replaced by a file", broken)]
        if mounted:
            (small / "earlier.txt").write_text("kept")
            targets.append(("full disk", small))
        for label, target in targets:
            fut = setter.set_parameters([Parameter("bag_dir", value=str(target))])
            assert spin_until(rig.node, fut.done, 5) and fut.result().results[0].successful
            if target == broken:
                broken.rmdir()
                broken.write_text("now a file")
            r = rig.plan(gait_type="two_phase", **PAPER)
            assert not r.success and r.error_code.val == PlanningErrorCode.RECORDING_FAILED, (label, r.message)
            assert "not recorded, not published" in r.message
            spin_until(rig.node, lambda: rig.published[-1] is not latched, 0.5)
            assert rig.published[-1] == latched
        if mounted:
            assert [p.name for p in small.iterdir()] == ["earlier.txt"]  # no partial bag left behind
            assert (small / "earlier.txt").read_text() == "kept"
        fut = setter.set_parameters([Parameter("bag_dir", value=str(rig.bag_dir))])
        assert spin_until(rig.node, fut.done, 5)
        again = rig.plan(gait_type="two_phase", **PAPER)
        assert again.success, again.message
        _bag_is_intact(earlier)
        _bag_is_intact(Path(again.bag_path))
    finally:
        rig.close()
        if mounted:
            subprocess.run(["umount", str(small)], capture_output=True)


# --- long run ----------------------------------------------------------------------------------------
def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS")


# Plans in the soak: a tiny configuration on every submission; BIPED_SOAK_PLANS=200 for the full soak (about 7 min).
SOAK_PLANS = int(os.environ.get("BIPED_SOAK_PLANS", "24"))


def test_soak_sequential_plans(ros, tmp_path):
    rig = Rig(tmp_path, "soak", f"planner_yaml:={fast_planner_yaml(tmp_path)}")
    n = SOAK_PLANS
    try:
        times, rss = [], []
        for i in range(n):
            gait = GAITS[i % 2]
            speed = 0.45 + 0.1 * ((i * 37) % 11) / 10
            r = rig.plan(gait_type=gait, speed=speed, step_length=0.4095, timeout=120)
            assert r.success, (i, r.message)
            times.append(r.metrics.solve_time)
            if i in (9, n - 1):
                rss.append(_rss_mb(rig.proc.pid))
        window = min(20, n // 2)
        first, last = statistics.median(times[:window]), statistics.median(times[-window:])
        print(f"\nsoak: {n} plans, RSS {rss[0]:.0f} MB after 10 -> {rss[1]:.0f} MB after {n}; "
              f"median solve {first * 1e3:.0f} ms (first {window}) -> {last * 1e3:.0f} ms (last {window}); "
              f"{len(rig.bags())} bags")
        assert rss[1] - rss[0] < 100.0 * n / 200 + 20.0  # the 200-plan budget, pro rata, plus allocator noise
        assert last < 3 * first
        assert len(rig.bags()) == n
    finally:
        rig.close()
