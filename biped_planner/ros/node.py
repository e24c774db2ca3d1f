"""biped_planner_node: a thin ROS 2 adapter over the planning core.

Action and service ~/plan_gait (biped_planner_interfaces/action/PlanGait with feedback and cancel, and
srv/PlanGait for one-shot calls; the two share the name, their DDS topics differ), and the same pair
~/plan_walk (action/PlanWalk, srv/PlanWalk: a walk from standing through segments to standing, as one
trajectory). Publishes ~/joint_trajectory, ~/zmp, ~/metrics, ~/markers and robot_description (reliable +
transient_local, depth 1), /diagnostics, and records every successful plan or walk as a rosbag2 MCAP bag.

Concurrency policy: one solve at a time, plans and walks alike. A service call that arrives during a solve is
answered BUSY at once; an action goal that arrives during a solve is rejected (the only reason this node rejects
a goal). The solve runs in a worker thread; the executor (multi-threaded) keeps serving parameters, BUSY
answers, cancel requests and feedback meanwhile. SIGINT / SIGTERM cancel a running solve, answer its caller
(CANCELLED), finish or remove a bag being written, and exit 0 within 2 s.
"""

from __future__ import annotations

import ctypes
import gc
import logging
import math
import os
import signal
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import rclpy
from biped_planner_interfaces.action import PlanGait as PlanGaitAction
from biped_planner_interfaces.action import PlanWalk as PlanWalkAction
from biped_planner_interfaces.msg import GaitMetrics, PlanningErrorCode, ZmpTrajectory
from biped_planner_interfaces.srv import PlanGait, PlanWalk
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from ..bags.rosbag import BagError
from ..core.answer import plan_with_library
from ..core.config import load_planner
from ..core.errors import (
    InvalidRequestError,
    PlanCancelledError,
    PlannerError,
    VerificationError,
)
from ..core.library.lookup import GaitLibrary, load_library
from ..core.locks import FifoLock
from ..core.multistep import SteppedSamples, validate_sample_rate
from ..core.planner import Planner, SolveProgress
from ..core.request import PlanRequest, validate_request
from ..core.urdf import make_urdf
from . import conversions
from .jtc import JtcConfig, trajectory_problems
from .markers import plan_markers
from .node_walk import WalkServing, _Job
from .outcome import ERROR_CODES, Outcome, source_text
from .params import MAX_SAMPLE_RATE_HZ, MAX_STEPS, PLANNER_YAML, ParameterTable, warm_up_profile_list
from .recording import record_plan
from .status import StatusPublishing

LATCHED = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
SENSOR_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)  # measured state: the latest message only
STREAM_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)  # ~/walk_stream: a walk's growing prefix
# Planner processes solving a walk's transient steps side by side (core.pool.PlannerProcesses; 0: in the node's
# process, one after the other). Environment BIPED_PLANNER_WALK_WORKERS (a planner.yaml key is to come).
WALK_WORKERS = int(os.environ.get("BIPED_PLANNER_WALK_WORKERS", "2"))
CONTROLLER_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.VOLATILE)  # what JTC's ~/joint_trajectory subscribes with
FEEDBACK_PERIOD_S = 0.1  # feedback at most 10 Hz
WARM_UP_DONE = "warm-up done"  # logged when the background warm-up ends (the memory benchmark waits for it)
POLL_S = 0.01  # how often a waiting callback looks at its job
ABANDON_AFTER_CANCEL_S = 0.15  # a job that does not stop by then (NLP build) is answered CANCELLED anyway
BAG_GRACE_S = 1.0  # after SIGINT / SIGTERM a bag being written may complete for this long, then it is removed
DRAIN_S = 1.5  # at shutdown: wait this long at most for callers to be answered
HANDOFF_S = 2e-4  # after each executor wait: the GIL released for the pool thread that takes the ready entity

class NodeNameInUse(RuntimeError):
    """Another node with this node's name and namespace is in the ROS graph."""



def _trim_memory() -> None:
    """Give freed heap back to the OS after a plan (large trajectories leave big free arenas behind)."""
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


class CoreLogBridge(logging.Handler):
    """The core's Python log records (logger "biped_planner": e.g. compiling the NLP's derivatives on a new
    machine) in the node's ROS log."""

    def __init__(self, ros_logger) -> None:
        super().__init__(logging.INFO)
        self.ros_logger = ros_logger

    def emit(self, record: logging.LogRecord) -> None:
        log = (self.ros_logger.error if record.levelno >= logging.ERROR else
               self.ros_logger.warning if record.levelno >= logging.WARNING else self.ros_logger.info)
        log(record.getMessage())


class PlannerNode(StatusPublishing, WalkServing, Node):
    """The planning node. `planner` may be injected (tests); else one is built from the YAML defaults."""

    def __init__(self, planner: Planner | None = None, **kwargs) -> None:
        super().__init__("biped_planner", **kwargs)
        self.core_log = CoreLogBridge(self.get_logger())
        # The handler forwards what the core logs; which levels it logs is the process's choice (main() below).
        logging.getLogger("biped_planner").addHandler(self.core_log)
        self.declare_parameter(PLANNER_YAML.name, PLANNER_YAML.default, PLANNER_YAML.descriptor())
        yaml_path = str(self.get_parameter(PLANNER_YAML.name).value)
        defaults = planner.params if planner else load_planner(yaml_path or None)
        self.params = ParameterTable(self, defaults)
        self._check_name_unique(float(self._param("unique_name_check_s")))
        if planner is None:
            overrides = {"intervals_per_phase": int(self._param("intervals_per_phase"))}
            if int(self._param("mesh_refinement_rounds")) >= 0:
                overrides["mesh"] = replace(defaults.mesh, max_rounds=int(self._param("mesh_refinement_rounds")))
            planner = Planner(params=defaults.with_overrides(**overrides), ipopt_options={
                "ipopt.max_wall_time": float(self._param("max_solve_time_s")),
                "ipopt.max_iter": int(self._param("max_iterations"))})
        self.planner = planner
        self.library = self._load_library(str(self._param("library_dir")))
        self._core_lock = FifoLock()  # the core's work (warm-up, plans, sampling) on one thread at a time
        self._solve_lock = threading.Lock()
        self._job: _Job | None = None
        self._stopping = threading.Event()
        self._stop_time = math.inf
        self._callers = 0  # callbacks still to answer (for the shutdown drain)
        self._callers_lock = threading.Lock()
        self._last_samples: SteppedSamples | None = None
        self._last_trajectory: JointTrajectory | None = None
        self._stats = {"plans": 0, "refused": 0, "last": None}
        group = ReentrantCallbackGroup()
        self.trajectory_pub = self.create_publisher(JointTrajectory, "~/joint_trajectory", LATCHED)
        self.zmp_pub = self.create_publisher(ZmpTrajectory, "~/zmp", LATCHED)
        self.metrics_pub = self.create_publisher(GaitMetrics, "~/metrics", LATCHED)
        self.markers_pub = self.create_publisher(MarkerArray, "~/markers", LATCHED)
        self.description_pub = self.create_publisher(String, "robot_description", LATCHED)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.preview_states_pub = self.create_publisher(JointState, "/joint_states", 10)
        self.preview_pose_pub = self.create_publisher(PoseStamped, "~/base_pose", 10)
        # The latest measured joints and base (PlanWalk use_measured_state; docs/closed_loop.md).
        self._measured: dict[str, object] = {}
        self.create_subscription(JointState, str(self._param("measured_joint_states_topic")),
                                 lambda m: self._measured.__setitem__("joints", m), SENSOR_QOS, callback_group=group)
        self.create_subscription(Odometry, str(self._param("measured_odometry_topic")),
                                 lambda m: self._measured.__setitem__("odometry", m), SENSOR_QOS,
                                 callback_group=group)
        self.walk_stream_pub = self.create_publisher(JointTrajectory, "~/walk_stream", STREAM_QOS)
        self.walk_pool = None
        self.walk_pool_warm_up: list = []  # the planner processes' background NLP builds (futures), once started
        if WALK_WORKERS > 0:
            from ..core.pool import PlannerProcesses, PlannerSpec

            self.walk_pool = PlannerProcesses(PlannerSpec(self.planner.robot, self.planner.params,
                                                          dict(self.planner._ipopt_options)), WALK_WORKERS)
        self.controller_pub = None
        if self._param("controller_topic"):
            self.controller_pub = self.create_publisher(
                JointTrajectory, str(self._param("controller_topic")), CONTROLLER_QOS, callback_group=group,
                event_callbacks=PublisherEventCallbacks(matched=self._on_controller_matched))
        self.description_pub.publish(String(data=make_urdf(self.planner.robot, tuple(self._param("joint_names")))))
        self.service = self.create_service(PlanGait, "~/plan_gait", self._on_service, callback_group=group)
        self.action = ActionServer(self, PlanGaitAction, "~/plan_gait", execute_callback=self._on_goal_execute,
                                   goal_callback=self._on_goal, cancel_callback=self._on_cancel,
                                   callback_group=group)
        self.walk_service = self.create_service(PlanWalk, "~/plan_walk", self._on_walk_service, callback_group=group)
        self.walk_action = ActionServer(self, PlanWalkAction, "~/plan_walk",
                                        execute_callback=self._on_walk_goal_execute,
                                        goal_callback=lambda goal: self._on_goal(goal, "plan_walk"),
                                        cancel_callback=self._on_cancel, callback_group=group)
        self.create_timer(1.0, self._publish_diagnostics, callback_group=group)
        self._preview_timer = None
        self._preview_t0 = time.monotonic()
        self.add_post_set_parameters_callback(lambda _: self._update_preview())  # preview on/off at run time
        self._update_preview()
        if self._param("warm_up"):
            threading.Thread(target=self.warm_up, name="nlp_warm_up", daemon=True).start()
        self.get_logger().info(f"ready: actions and services {self.resolve_service_name('~/plan_gait')}, "
                               f"{self.resolve_service_name('~/plan_walk')} "
                               "(one solve at a time: service BUSY, action goal rejected)")

    def destroy_node(self) -> None:
        logging.getLogger("biped_planner").removeHandler(self.core_log)
        if self.walk_pool is not None:
            self.walk_pool.close()
        super().destroy_node()

    def _param(self, name: str):
        return self.params.value(name)

    def _check_name_unique(self, wait_s: float) -> None:
        """Raise NodeNameInUse if discovery shows another node of this name within wait_s seconds."""
        me = (self.get_name(), self.get_namespace())
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            if self.get_node_names_and_namespaces().count(me) > 1:
                fqn = self.get_fully_qualified_name()
                raise NodeNameInUse(
                    f"a node named {fqn} is already running in ROS domain {os.environ.get('ROS_DOMAIN_ID', '0')}; "
                    "two would both answer every request and both record. Rename this one, e.g. "
                    "`--ros-args -r __node:=biped_planner_2` or `-r __ns:=/robot2`")
            time.sleep(0.05)

    def _load_library(self, setting: str) -> GaitLibrary | None:
        """The gait library of `library_dir`, or None (none configured; or unusable: a warning, plans go cold)."""
        loaded = load_library(setting, self.planner.robot, self.planner.params)
        (self.get_logger().warning if loaded.refused else self.get_logger().info)(loaded.message)
        return loaded.library

    def warm_up(self) -> None:
        """Build the NLPs and solvers a request needs (first meshes, the library's common meshes): the default
        profile's first, then those of the library's other profiles."""
        t0 = start = time.perf_counter()
        default = self.planner.params.default_profile
        every = (default, *(p for p in (self.library.profiles if self.library else ()) if p != default))
        profiles = warm_up_profile_list(str(self._param("warm_up_profiles")), every)
        for profile in profiles:  # the lock is released in between: a request waits for one profile's builds at most
            with self._core_lock:
                self.planner.warm_up(start_meshes=self.library.meshes_of(profile) if self.library else {},
                                     profiles=(profile,))
        meshes = {k: c for k, c in (self.library.meshes if self.library else {}).items() if k[1] in profiles}
        built = "first-mesh NLPs of both gaits" + "".join(f", {g} {p} {list(c)}" for (g, p), c in meshes.items())
        self.get_logger().info(f"{built} built in {time.perf_counter() - t0:.1f} s (profiles {', '.join(profiles)})")
        if self.library is not None:  # grid points then answer without a gate check (each was checked here)
            t0 = time.perf_counter()
            passed = self.library.restore_all(self.planner, lock=self._core_lock, first_profile=default,
                                              profiles=profiles)
            held = sum(e.request.profile in profiles for e in self.library.entries)
            self.get_logger().info(f"gait library: {passed} of {held} entries ({', '.join(profiles)}) restored and "
                                   f"verified in {time.perf_counter() - t0:.1f} s")
            t0 = time.perf_counter()
            pieces = self.library.restore_pieces(self.planner, profiles=profiles, lock=self._core_lock)
            held = sum(p.request.profile in profiles for p in self.library.pieces.values())
            self.get_logger().info(f"gait library: {pieces} of {held} stored walk pieces restored and verified in "
                                   f"{time.perf_counter() - t0:.1f} s")
        # What the warm-up built (NLPs, solvers, the library's restored plans) lives as long as the node: out of the
        # cyclic collector's way, so that a full collection during a request (60-100 ms with all of it, measured
        # in a warm node) walks only what requests allocate. It stays collectable by reference counting.
        gc.freeze()
        self.get_logger().info(f"{WARM_UP_DONE} in {time.perf_counter() - start:.1f} s")
        if self.walk_pool is not None and self.library is not None:  # then the walk pool's processes, in the background
            from ..core.walk import build_transient_nlps

            meshes = self.library.meshes_of(default)
            self.walk_pool_warm_up = self.walk_pool.on_every_process(build_transient_nlps, (default, meshes))
            for f in self.walk_pool_warm_up:
                f.add_done_callback(lambda f: self.get_logger().info(
                    f"walk planner process: transient NLPs on {meshes} built in {f.result():.1f} s"
                    if f.exception() is None else f"walk planner process: warm-up failed: {f.exception()!r}"))

    # --- shutdown -------------------------------------------------------------------------------
    def request_stop(self) -> None:
        """Cancel the running solve; callers are answered CANCELLED; no new solve starts."""
        if not self._stopping.is_set():
            self._stop_time = time.monotonic()
            self._stopping.set()
        job = self._job
        if job is not None:
            job.cancel.set()

    def pending_callers(self) -> int:
        """Callbacks that have not answered yet."""
        return self._callers

    def recording(self) -> bool:
        """A worker thread is writing a bag (it completes within BAG_GRACE_S or is removed). A worker inside
        an NLP build, which cannot be interrupted, is not waited for: it publishes and records nothing."""
        job = self._job
        return job is not None and job.stage == "recording"

    def _recording_aborted(self) -> bool:
        return time.monotonic() - self._stop_time > BAG_GRACE_S

    # --- service and action ---------------------------------------------------------------------
    def _on_service(self, request: PlanGait.Request, response: PlanGait.Response) -> PlanGait.Response:
        if not self._solve_lock.acquire(blocking=False):
            outcome = self._refused(PlanningErrorCode.BUSY, "another plan is being solved; try again")
        else:
            outcome = self._serve(request, threading.Event(), None)
        return outcome.fill(response)

    def _on_goal(self, goal, what: str = "plan_gait") -> GoalResponse:
        if self._stopping.is_set() or not self._solve_lock.acquire(blocking=False):
            self.get_logger().warning(f"{what} goal rejected: another plan is being solved (BUSY)")
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT  # the accepted goal owns the solve lock until its job ends

    def _on_cancel(self, goal_handle) -> CancelResponse:
        job = self._job
        if job is not None:
            job.cancel.set()
        return CancelResponse.ACCEPT

    @staticmethod
    def _solver_feedback(fb, p: SolveProgress | None) -> None:
        """Copy the solver's latest iteration into a PlanGait or PlanWalk feedback message."""
        if p is not None:
            fb.iteration, fb.objective = int(p.iteration), float(p.objective)
            fb.primal_infeasibility = float(p.primal_infeasibility)
            fb.dual_infeasibility = float(p.dual_infeasibility)
            fb.refinement_round = int(p.refinement_round)
            fb.intervals_per_phase = [int(n) for n in p.intervals_per_phase]

    @staticmethod
    def _finish_goal(goal_handle, outcome, result):
        """End a goal as its outcome says (succeeded, canceled on a requested cancel, else aborted)."""
        if outcome.success:
            goal_handle.succeed()
        elif outcome.code == PlanningErrorCode.CANCELLED and goal_handle.is_cancel_requested:
            goal_handle.canceled()
        else:
            goal_handle.abort()
        return result

    def _on_goal_execute(self, goal_handle) -> PlanGaitAction.Result:
        def feedback(job: _Job) -> None:
            fb = PlanGaitAction.Feedback(stage=job.stage, elapsed=time.monotonic() - job.started)
            self._solver_feedback(fb, job.progress)
            goal_handle.publish_feedback(fb)

        cancel = threading.Event()
        outcome = self._serve(goal_handle.request, cancel, feedback, lambda: goal_handle.is_cancel_requested)
        return self._finish_goal(goal_handle, outcome, outcome.fill(PlanGaitAction.Result()))

    def _serve(self, request, cancel: threading.Event, feedback, cancel_requested=lambda: False,
               what: str = "plan_gait") -> Outcome:
        """Run one plan or walk (the solve lock is held by the caller) in a worker thread; wait for it, or for a
        cancel."""
        with self._callers_lock:
            self._callers += 1
        try:
            job = _Job(cancel=cancel, what=what)
            if self._stopping.is_set():
                self._solve_lock.release()
                return self._refused(PlanningErrorCode.CANCELLED, "node is shutting down", what)
            self._job = job
            threading.Thread(target=self._work, args=(request, job), name=f"{what}_job", daemon=True).start()
            sent, cancelled_at = 0.0, math.inf
            while not job.done.wait(POLL_S):
                if self._stopping.is_set() or cancel_requested():
                    cancel.set()
                if cancel.is_set():
                    cancelled_at = min(cancelled_at, time.monotonic())
                    if time.monotonic() - cancelled_at > ABANDON_AFTER_CANCEL_S and job.stage != "recording":
                        # Not stopped by now (an NLP build or a verification cannot be interrupted): answer anyway;
                        # the worker publishes nothing (it checks the cancel before recording) and frees the lock.
                        return self._refused(PlanningErrorCode.CANCELLED, f"cancelled while {job.stage}", what)
                if feedback is not None and time.monotonic() - sent >= FEEDBACK_PERIOD_S:
                    sent = time.monotonic()
                    feedback(job)
            return job.outcome
        finally:
            with self._callers_lock:
                self._callers -= 1

    def _refused(self, code: int, message: str, what: str = "plan_gait") -> Outcome:
        self.get_logger().warning(f"{what} refused ({conversions.CODE_NAMES.get(code, code)}): {message}")
        self._stats["refused"] += 1
        self._stats["last"] = (code, message, None)
        self._publish_diagnostics()
        return Outcome(False, code, message)

    def _work(self, request, job: _Job) -> None:
        """Worker thread: plan, convert, check, record, publish; always ends with job.outcome and the lock free."""
        what = job.what
        try:
            with self._core_lock:  # after the warm-up: CasADi work on two threads at once can crash
                job.outcome = self._plan_walk(request, job) if what == "plan_walk" else self._plan(request, job)
        except PlannerError as exc:
            code = next((c for cls, c in ERROR_CODES.items() if isinstance(exc, cls)), PlanningErrorCode.INTERNAL_ERROR)
            stopping = code == PlanningErrorCode.CANCELLED and self._stopping.is_set()
            reason = "node is shutting down: " if stopping else ""
            job.outcome = self._refused(code, reason + str(exc), what)
        except BagError as exc:
            job.outcome = self._refused(PlanningErrorCode.RECORDING_FAILED, f"plan not recorded, not published: {exc}",
                                        what)
        except Exception as exc:  # keep serving whatever happens  # noqa: BLE001
            self.get_logger().error(f"internal error: {exc!r}")
            job.outcome = self._refused(PlanningErrorCode.INTERNAL_ERROR, f"internal error: {exc!r}", what)
        finally:
            self._job = None
            job.done.set()
            self._solve_lock.release()
            if job.trim_memory:
                _trim_memory()

    def _rate(self, request, default: str = "sample_rate_hz") -> float:
        """The request's sample rate (0: the node's parameter `default`), checked."""
        rate = float(request.sample_rate) if request.sample_rate != 0.0 else float(self._param(default))
        if not math.isfinite(rate) or not 0.0 < rate <= MAX_SAMPLE_RATE_HZ:
            raise InvalidRequestError("sample_rate", f"must lie in (0, {MAX_SAMPLE_RATE_HZ:g}] Hz, got {rate:g}")
        return rate

    def _default_weight(self) -> float | None:
        """A request without a weight of its own: the node's `weight` parameter, or None while that is the
        planner's default (planner.yaml objective.fallback_weights then apply where the default has no plan)."""
        weight = float(self._param("weight"))
        return None if weight == self.planner.params.weight else weight

    def _knobs(self, request) -> tuple[PlanRequest, int, float]:
        """The core request with the node's defaults filled in, checked before any solve."""
        rate = self._rate(request)
        steps = int(request.num_steps) or int(self._param("num_steps"))
        if not 1 <= steps <= MAX_STEPS:
            raise InvalidRequestError("num_steps", f"must lie in [1, {MAX_STEPS}], got {steps}")
        plan_request = PlanRequest(
            gait_type=request.gait_type, speed_m_s=request.speed, step_length_m=request.step_length,
            weight=request.weight if request.use_weight else self._default_weight(),
            clearance_height_m=(request.clearance if request.clearance != 0.0
                                else float(self._param("clearance_height_m"))),
            guess=request.initial_guess or "default", seed=int(request.seed),
            profile=request.profile or str(self._param("profile")))
        checked = validate_request(plan_request, self.planner.params)
        validate_sample_rate(rate, checked.step_period_s)
        return plan_request, steps, rate

    def _content(self) -> conversions.TrajectoryContent:
        return conversions.TrajectoryContent(velocities=bool(self._param("trajectory_velocities")),
                                             accelerations=bool(self._param("trajectory_accelerations")),
                                             efforts=bool(self._param("trajectory_efforts")))

    def jtc_config(self) -> JtcConfig:
        """The controller configuration this node's trajectories are checked against (docs/controllers/)."""
        return JtcConfig(joints=tuple(self._param("joint_names")),
                         command_interfaces=tuple(self._param("controller_command_interfaces")),
                         allow_nonzero_velocity_at_trajectory_end=True)

    def _progress(self, job: _Job):
        def on_progress(p: SolveProgress) -> None:
            job.stage, job.progress = "solving", p
        return on_progress

    def _publish(self, samples: SteppedSamples, trajectory: JointTrajectory, zmp: ZmpTrajectory,
                 metrics: GaitMetrics, frame: str, controller_stamp=None) -> None:
        """Publish a complete, verified, recorded plan or walk on the latched topics (and the controller's: with
        controller_stamp, a streamed walk, on its stream's timeline)."""
        self.trajectory_pub.publish(trajectory)
        self.zmp_pub.publish(zmp)
        self.metrics_pub.publish(metrics)
        self.markers_pub.publish(plan_markers(samples, frame))
        self._last_samples = samples  # numpy arrays, for the preview
        self._preview_t0 = time.monotonic()
        if self.controller_pub is not None:  # keep the (large) message only when it may have to be re-sent
            self._last_trajectory = trajectory
            if controller_stamp is not None:
                trajectory.header.stamp = controller_stamp
            self.controller_pub.publish(trajectory)
            trajectory.header.stamp = Time().to_msg()

    def _plan(self, request, job: _Job) -> Outcome:
        received = self.get_clock().now().to_msg()
        plan_request, steps, rate = self._knobs(request)
        self.get_logger().info(f"planning {plan_request.gait_type} at {plan_request.speed_m_s:g} m/s, step "
                               f"{plan_request.step_length_m:g} m ({plan_request.profile} profile), {steps} steps")
        found = plan_with_library(self.planner, self.library, plan_request, progress=self._progress(job),
                                  cancel=job.cancel, predictor=bool(self._param("library_predictor")))
        plan = found.plan
        job.trim_memory = found.source != "restored"
        job.stage = "verifying"
        frame = str(self._param("frame_id"))
        samples, trajectory, zmp, metrics, resolved = conversions.plan_messages(
            plan, steps, rate, list(self._param("joint_names")), str(self._param("first_support_leg")), frame,
            self.planner.params.friction_coefficient, self._content())
        resolved.header.stamp = received
        problems = trajectory_problems(trajectory, self.jtc_config())
        if problems:
            raise VerificationError("trajectory fails joint_trajectory_controller's rules: " + "; ".join(problems[:3]))
        if job.cancel.is_set():
            raise PlanCancelledError(plan.solver.iterations, time.monotonic() - job.started)
        job.stage = "recording"
        bag_path = ""
        if self._param("record_bags"):
            bag_path = str(record_plan(Path(str(self._param("bag_dir"))), resolved, trajectory, zmp, metrics,
                                       samples, frame, self._topic_names(), abort=self._recording_aborted))
        self._publish(samples, trajectory, zmp, metrics, frame)  # only a complete, verified, recorded plan
        message = (f"{plan.gait.name}: {source_text(found)}, {plan.solver.iterations} iterations, "
                   f"{plan.solver.solve_time_s:.2f} s, "
                   f"mesh {list(metrics.intervals_per_phase)}, energy {plan.metrics['energy_j']:.2f} J, "
                   f"transition margin {plan.metrics['transition_margin_m']:.4f} m")
        self.get_logger().info(message + (f"; bag {bag_path}" if bag_path else ""))
        self._stats["plans"] += 1
        self._stats["last"] = (PlanningErrorCode.SUCCESS, message, metrics)
        self._publish_diagnostics()
        return Outcome(True, PlanningErrorCode.SUCCESS, message, trajectory, zmp, metrics, bag_path, found.answer_path)

    def _topic_names(self) -> dict[str, str]:
        return {"request": self.resolve_topic_name("~/plan_request"),
                "walk_request": self.resolve_topic_name("~/walk_request"), "trajectory": self.trajectory_pub.topic_name,
                "zmp": self.zmp_pub.topic_name, "metrics": self.metrics_pub.topic_name,
                "base_pose": self.resolve_topic_name("~/base_pose")}

    # --- controller, preview, diagnostics -------------------------------------------------------
    def _on_controller_matched(self, info) -> None:
        if info.current_count_change > 0 and self._last_trajectory is not None:
            self.get_logger().info(f"a subscriber matched {self.controller_pub.topic_name}: re-sending the last plan")
            self.controller_pub.publish(self._last_trajectory)


def _exit_now(code: int) -> None:
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def main(args: list[str] | None = None) -> None:
    """Entry point: spin until SIGINT / SIGTERM, then cancel, answer callers and exit 0 within 2 s."""
    # rclpy's own handlers would shut the context down under running callbacks (callers never answered), and
    # a background job of a non-interactive shell inherits SIGINT ignored: install ours, unconditionally.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    logging.getLogger("biped_planner").setLevel(logging.INFO)  # this process: the core's INFO in the node's log
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    try:
        node = PlannerNode()
    except NodeNameInUse as exc:
        print(f"biped_planner_node: refusing to start: {exc}", file=sys.stderr)
        rclpy.shutdown()
        _exit_now(1)
    except Exception as exc:  # e.g. a parameter override that fails validation  # noqa: BLE001
        print(f"biped_planner_node: cannot start: {exc}", file=sys.stderr)
        rclpy.shutdown()
        _exit_now(1)
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(node)
    try:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)  # the handlers run between waits: at most 50 ms late
            # Let a pool thread take the entity just handed out: rclpy's MultiThreadedExecutor reports it ready
            # (and queues another handler) on every wait until then, and this loop, holding the GIL, queued 760-5,651
            # handlers a second: the 50 Hz preview played at 3-26 Hz (tests/test_action.py); with this, at most 2.
            time.sleep(HANDOFF_S)
        t0 = time.monotonic()
        node.get_logger().info("signal received: cancelling, answering callers, shutting down")
        node.request_stop()
        while (node.pending_callers() or node.recording()) and time.monotonic() - t0 < DRAIN_S:
            executor.spin_once(timeout_sec=0.01)
            time.sleep(HANDOFF_S)
        end = time.monotonic() + 0.15  # let the last responses and results leave
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    executor.shutdown(timeout_sec=0.2)
    node.destroy_node()
    if rclpy.ok():
        rclpy.shutdown()
    # Everything is answered, recorded (fsync'd) and torn down. Do not wait for the interpreter's teardown
    # (>1 s with CasADi / DDS loaded) or for a worker still inside an NLP build, which cannot be interrupted.
    _exit_now(0)


if __name__ == "__main__":
    main()
