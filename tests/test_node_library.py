"""The node with a gait library: a request on a grid point is answered from its entry (verified by the node's gate, no
solve), a nearby one starts from the nearest entry, and a library built for other parameters is refused
with a warning while the node plans cold. A tiny library for the fast test configuration (coarse mesh,
open gate) keeps this quick; the library's physics and speed are tests/test_library.py's and the bench's."""

from __future__ import annotations

import pytest

from biped_planner.core.config import load_planner
from biped_planner.core.library.build import build_library
from biped_planner.core.library.lookup import GaitLibrary
from biped_planner.core.library.store import LibraryGrid, default_library_dir
from biped_planner.core.pool import PlannerSpec
from biped_planner.core.request import PlanRequest, validate_request
from tests.ros_helpers import call, fast_planner_yaml, isolated_ros_env, spin_until, start_node, stop_node

pytestmark = [pytest.mark.ros, pytest.mark.slow]
rclpy = pytest.importorskip("rclpy")
from biped_planner_interfaces.msg import PlanningErrorCode  # noqa: E402
from biped_planner_interfaces.srv import PlanGait  # noqa: E402

DEFAULT_PROFILE = load_planner().default_profile  # what a request without a profile asks for
GRID = LibraryGrid(speeds_m_s=(0.48, 0.52), step_lengths_m=(0.40,), gaits=("two_phase",), profiles=(DEFAULT_PROFILE,))


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("node_library")
    yaml = fast_planner_yaml(tmp)
    library = tmp / "library"
    summary = build_library(library, GRID, spec=PlannerSpec(params=load_planner(yaml)), workers=1,
                            neighbour_passes=0)
    assert summary.verified == 2, summary.line()
    other = _other_friction_yaml(tmp_path_factory.mktemp("other_cfg"))  # a parameter the library depends on
    procs = {"with": start_node(tmp / "bags", tmp / "with.log", f"planner_yaml:={yaml}", f"library_dir:={library}",
                                namespace="/lib"),
             "stale": start_node(tmp / "bags2", tmp / "stale.log", f"planner_yaml:={other}",
                                 f"library_dir:={library}", namespace="/stale"),
             # warm-up in the background while the first request arrives (CasADi on two threads crashed once)
             "warm": start_node(tmp / "bags3", tmp / "warm.log", f"planner_yaml:={yaml}", f"library_dir:={library}",
                                "warm_up:=true", namespace="/warm")}
    isolated_ros_env()
    rclpy.init()
    node = rclpy.create_node("test_node_library")
    clients = {k: node.create_client(PlanGait, f"/{ns}/biped_planner/plan_gait")
               for k, ns in (("with", "lib"), ("stale", "stale"), ("warm", "warm"))}
    try:
        for k, c in clients.items():
            assert c.wait_for_service(timeout_sec=30), (tmp / f"{k}.log").read_text()
        yield {"node": node, "clients": clients, "tmp": tmp, "procs": procs}
    finally:
        node.destroy_node()
        rclpy.shutdown()
        for p in procs.values():
            stop_node(p)


def _other_friction_yaml(folder):
    import yaml

    path = fast_planner_yaml(folder)
    d = yaml.safe_load(path.read_text())
    d["contact"]["friction_coefficient"] = 0.69
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


def plan(rig, which: str, speed: float, step: float) -> PlanGait.Response:
    req = PlanGait.Request(gait_type="two_phase", speed=speed, step_length=step, num_steps=1)
    return call(rig["node"], rig["clients"][which], req)


def test_the_shipped_library_matches_this_configuration():
    """A planner.yaml / robot.yaml edit that changes solutions must come with a rebuilt library/ (the node would
    refuse the stale one and plan cold): `biped-planner library build --out library --spacing 0.15`."""
    path = default_library_dir()
    assert path is not None, "no library/ shipped"
    library = GaitLibrary.load(path)
    meshes = library.meshes
    assert set(library.profiles) == {"paper", "robust"}  # the default profile's requests start from it too
    assert set(meshes) == {(g, p) for g in ("two_phase", "three_phase") for p in ("paper", "robust")}
    assert len(library) >= 200
    # Every entry off its common mesh was tried there (`library remesh`) and says why it keeps its own (it needs
    # more intervals, or the gate refused it there): the wider box's slow long and fast short steps mostly do.
    off = [e for e in library.entries if e.counts != meshes[(e.request.gait_type, e.request.profile)]]
    assert all(e.own_mesh_reason for e in off), [e.key for e in off if not e.own_mesh_reason]
    # Inside the 10 x 10 grid's box, where most requests fall, a library start seldom builds an NLP. (243 of 344 were on
    # it, 70.6 %; 239 since four 0.22 m two-phase entries need finer double supports for each joint's missing torque,
    # docs/library.md: the bound went from 70 % to 69 % with them.)
    inner = [e for e in library.entries
             if 0.15 <= e.request.step_length_m <= 0.65 and 0.1 <= e.request.speed_m_s <= 1.3]
    off_keys = {e.key for e in off}
    on_common = sum(e.key not in off_keys for e in inner)
    assert on_common >= 0.69 * len(inner), (on_common, len(inner))


def test_a_grid_point_is_answered_from_the_library(rig):
    r = plan(rig, "with", 0.52, 0.40)
    assert r.success and r.error_code.val == PlanningErrorCode.SUCCESS, r.message
    assert r.answer_path == "restored", (r.answer_path, r.message)
    assert f"library entry two_phase-{DEFAULT_PROFILE}-v0.520000-L0.400000" in r.message, r.message  # which entry
    assert r.trajectory.points and r.metrics.speed == pytest.approx(0.52)


def test_a_nearby_request_starts_from_the_nearest_entry(rig):
    r = plan(rig, "with", 0.505, 0.404)
    assert r.success, r.message
    assert r.answer_path == "library_start", (r.answer_path, r.message)
    assert f"library entry two_phase-{DEFAULT_PROFILE}-v0.520000-L0.400000" in r.message, r.message  # which entry
    assert r.metrics.speed == pytest.approx(0.505) and r.metrics.step_length == pytest.approx(0.404)


def test_a_library_of_other_parameters_is_refused_and_the_node_plans_cold(rig):
    log = (rig["tmp"] / "stale.log").read_text()
    assert "gait library not used" in log and "rebuild it" in log, log
    r = plan(rig, "stale", 0.52, 0.40)
    assert r.success and r.answer_path == "cold", (r.answer_path, r.message)


def test_a_request_during_the_background_warm_up_is_served(rig):
    r = plan(rig, "warm", 0.505, 0.404)
    log = (rig["tmp"] / "warm.log").read_text()
    assert r.success and r.answer_path == "library_start", (r.answer_path, log)
    assert rig["procs"]["warm"].poll() is None, log
    assert "built in" in log, log  # the warm-up ran (first meshes and the library's common mesh)


def test_the_warm_up_hands_the_core_lock_to_a_waiting_request():
    """The warm-up releases the core lock between profiles and asks for it again at once: a request queued in
    the meantime goes first (threading.Lock let the warm-up straight back in: the request waited ~36 s)."""
    import threading
    import time

    from biped_planner.core.locks import FifoLock

    lock, order = FifoLock(), []

    def request() -> None:
        with lock:
            order.append("request")

    with lock:  # the warm-up's first profile
        waiter = threading.Thread(target=request)
        waiter.start()
        deadline = time.monotonic() + 10.0
        while lock._tickets < 2 and time.monotonic() < deadline:  # the request is queued
            time.sleep(0.001)
    with lock:  # the next profile
        order.append("warm-up")
    waiter.join(timeout=10.0)
    assert order == ["request", "warm-up"]


def test_a_waiter_that_gives_up_does_not_block_the_core_lock():
    """A thread interrupted while it waits for its turn leaves the queue: the next one still gets the lock."""
    import threading

    from biped_planner.core.locks import FifoLock

    class InterruptedWait(threading.Condition):
        def wait_for(self, predicate, timeout=None):  # noqa: ANN001, ANN202
            raise KeyboardInterrupt

    lock = FifoLock()
    with lock:
        normal, lock._turn = lock._turn, InterruptedWait()
        with pytest.raises(KeyboardInterrupt):
            lock.__enter__()  # the second ticket gives up while it waits
        lock._turn = normal
    got = threading.Event()

    def third() -> None:
        with lock:
            got.set()

    waiter = threading.Thread(target=third)
    waiter.start()
    waiter.join(timeout=10.0)
    assert got.is_set()


def test_warm_up_profiles_names_the_profiles_the_warm_up_builds(tmp_path):
    from biped_planner.ros.params import warm_up_profile_list

    assert warm_up_profile_list("all", ("robust", "paper")) == ("robust", "paper")
    assert warm_up_profile_list(" robust ", ("robust", "paper")) == ("robust",)
    assert warm_up_profile_list("paper, robust", ("robust",)) == ("paper", "robust")
    for bad in ("bogus,paper", "all,paper"):  # the node refuses to start, saying why
        proc = start_node(tmp_path, tmp_path / "bad.log", f"warm_up_profiles:={bad}")
        proc.wait(timeout=60)
        log = (tmp_path / "bad.log").read_text()
        assert proc.returncode != 0 and "warm_up_profiles: must be 'all' or a comma-separated list" in log, log


# --- library_predictor through the node, with the shipped library and the real gate (issue 38) -----------------------
PREDICTOR_NODES = {"pred": (), "nopred": ("library_predictor:=false",)}


@pytest.fixture(scope="module")
def predictor_rig(tmp_path_factory):
    """Two nodes on the shipped library with planner.yaml's gate, alike but for library_predictor."""
    tmp = tmp_path_factory.mktemp("node_predictor")
    procs = {k: start_node(tmp / f"bags_{k}", tmp / f"{k}.log", "library_dir:=default", *extra, namespace=f"/{k}")
             for k, extra in PREDICTOR_NODES.items()}
    isolated_ros_env()
    owned = not rclpy.ok()  # the module's other rig may hold rclpy already (module fixtures live to the module's end)
    if owned:
        rclpy.init()
    node = rclpy.create_node("test_node_predictor")
    clients = {k: node.create_client(PlanGait, f"/{k}/biped_planner/plan_gait") for k in PREDICTOR_NODES}
    try:
        for k, c in clients.items():
            assert c.wait_for_service(timeout_sec=60), (tmp / f"{k}.log").read_text()
        yield {"node": node, "clients": clients, "tmp": tmp}
    finally:
        node.destroy_node()
        if owned:
            rclpy.shutdown()
        for p in procs.values():
            stop_node(p)


def _both(rig, speed: float, step: float) -> dict[str, PlanGait.Response]:
    """The same request to both nodes at once (separate processes: the solves run side by side)."""
    req = PlanGait.Request(gait_type="two_phase", speed=speed, step_length=step, num_steps=1)
    futures = {k: c.call_async(req) for k, c in rig["clients"].items()}
    assert spin_until(rig["node"], lambda: all(f.done() for f in futures.values()), 300), "no answer in 300 s"
    return {k: f.result() for k, f in futures.items()}


def test_library_predictor_false_starts_from_the_entry_where_the_default_starts_from_its_prediction(predictor_rig):
    """Beside a shipped entry (3e-4 in speed): with library_predictor (default) the node answers from the entry's
    predicted optimum (the answer, or IPOPT's start from it), with library_predictor:=false from the entry itself,
    in more iterations; both through the node's real gate. The grid point first: the node's gate judges the entry
    (building its mesh's NLP: the answer path never builds one to predict)."""
    library = GaitLibrary.load(default_library_dir())
    params = load_planner()
    paper = validate_request(PlanRequest("two_phase", params.paper_speed_m_s, params.paper_step_length_m), params)
    entry, _ = library.nearest(paper, on_common_mesh_within=1.0)
    v, step = entry.request.speed_m_s, entry.request.step_length_m
    for k, r in _both(predictor_rig, v, step).items():
        assert r.success and r.answer_path == "restored", (k, r.answer_path, r.message)
    answers = _both(predictor_rig, v * (1 + 3e-4), step)
    pred, nopred = answers["pred"], answers["nopred"]
    assert pred.success and nopred.success, (pred.message, nopred.message)
    assert pred.answer_path in ("predictor", "predictor_corrector"), (pred.answer_path, pred.message)
    assert f"predicted from library entry {entry.key}" in pred.message, pred.message
    assert nopred.answer_path == "library_start", (nopred.answer_path, nopred.message)
    assert f"started from library entry {entry.key}" in nopred.message and "predict" not in nopred.message, \
        nopred.message
    assert nopred.metrics.iterations > pred.metrics.iterations, (nopred.metrics.iterations, pred.metrics.iterations)
    for r in answers.values():
        assert r.metrics.speed == pytest.approx(v * (1 + 3e-4)) and r.trajectory.points and r.bag_path
