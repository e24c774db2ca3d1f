"""The walk half of biped_planner_node (PlannerNode mixes it in): ~/plan_walk's service and action, a measured
start state, the walk stream, and the walk's answer."""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from biped_planner_interfaces.action import PlanWalk as PlanWalkAction
from biped_planner_interfaces.msg import PlanningErrorCode
from biped_planner_interfaces.srv import PlanWalk
from rclpy.time import Time

from ..core.answer import plan_with_library
from ..core.errors import (
    InvalidRequestError,
    PlanCancelledError,
    VerificationError,
)
from ..core.library.pieces import library_steps
from ..core.multistep import concatenate_steps, validate_sample_rate
from ..core.planner import SolveProgress
from ..core.request import PlanRequest
from ..core.solution import GaitPlan
from ..core.state import BASE_FIELDS, BaseState, MeasuredState, ModelState, StateTolerances, to_model_state
from ..core.walk import WalkProgress, WalkRequest, WalkSegment, plan_walk, validate_walk
from . import conversions
from .jtc import JtcConfig, trajectory_problems
from .outcome import Outcome, WalkOutcome
from .recording import record_walk

# A walk's first streamed steps start this long after they are published (header.stamp), so that they arrive
# before their first point is due; later chunks carry the same stamp (the same timeline, extended).
STREAM_LEAD_S = 0.2
# A walk's trajectory points (all steps, at its sample rate) at most: about 40 MB of JointTrajectory. Refused
# before any solve (estimated from the periodic steps), INVALID_REQUEST naming `segments`.
MAX_WALK_POINTS = 200_000


@dataclass
class _WalkStream:
    """A walk's streamed chunks (PlannerNode._walk_stream); called by plan_walk with the planned leading steps.

    A prefix is held (`pending`) while the walk's next steps come from this process without a solve, and sent
    by flush(): at the walk's next step (its progress), before a periodic step is looked up or planned, and when
    plan_walk returns; a prefix that arrives while a step is being solved in the planner processes goes out at
    once. A walk whose steps are all stored is then one chunk, the whole walk: its samples and message are the
    walk's own (`last`), not built again."""

    stamp: object = None  # builtin_interfaces/Time: the walk's start on the stream, once a chunk went out
    start_ns: int = 0
    duration_s: float = 0.0  # walk time the chunks sent so far cover
    first_step_s: float = math.nan  # from the job's start to the first chunk out
    chunks: list = field(default_factory=list)  # (s after the job's start, steps, walk s covered, slack s)
    callback: object = None  # sends a prefix
    pending: list | None = None  # a prefix not sent yet
    hold: object = None  # () -> bool: whether a prefix may wait for the next flush
    last: tuple | None = None  # (steps, samples, chunk message) of the last chunk sent

    def __call__(self, prefix) -> None:
        if self.hold is not None and self.hold():
            self.pending = list(prefix)
        else:
            self.pending = None
            self.callback(prefix)

    def flush(self) -> None:
        prefix, self.pending = self.pending, None
        if prefix is not None:
            self.callback(prefix)

    def whole(self, steps) -> tuple | None:
        """(samples, message) of the last chunk sent when it is exactly these steps, else None."""
        if self.last is None or len(self.last[0]) != len(steps) or \
                any(a.plan is not b.plan for a, b in zip(self.last[0], steps)):
            return None
        return self.last[1], self.last[2]


class _TrackedPool:
    """The walk pool as plan_walk sees it, telling whether a step it was given is still being solved."""

    def __init__(self, pool) -> None:
        self._pool = pool
        self._futures: list = []

    def submit(self, *args, **kwargs):
        future = self._pool.submit(*args, **kwargs)
        self._futures.append(future)
        return future

    def solving(self) -> bool:
        """A submitted step not finished, or finished with an error (plan_walk then plans it here)."""
        def open_(f) -> bool:
            if not f.done():
                return True
            try:
                return f.exception(timeout=0) is not None
            except BaseException:  # noqa: BLE001  cancelled
                return True
        return any(open_(f) for f in self._futures)

    def __getattr__(self, name: str):
        return getattr(self._pool, name)


@dataclass
class _Job:
    """One solve in its worker thread."""

    cancel: threading.Event
    what: str = "plan_gait"  # the interface served: plan_gait | plan_walk
    started: float = field(default_factory=time.monotonic)
    stage: str = "building"
    progress: SolveProgress | None = None
    walk: WalkProgress | None = None  # a walk: the step being planned
    outcome: Outcome | None = None
    done: threading.Event = field(default_factory=threading.Event)
    # A solve leaves large free arenas behind; an answer from a kept library plan does not, and a full
    # gc.collect() holds the GIL for 20-45 ms, which would delay that answer's response.
    trim_memory: bool = True


class WalkServing:
    """PlannerNode's walks (a mixin: it uses the node's parameters, publishers, planner and solve lock)."""

    def _on_walk_service(self, request: PlanWalk.Request, response: PlanWalk.Response) -> PlanWalk.Response:
        if not self._solve_lock.acquire(blocking=False):
            outcome = self._refused(PlanningErrorCode.BUSY, "another plan is being solved; try again", "plan_walk")
        else:
            outcome = self._serve(request, threading.Event(), None, what="plan_walk")
        return outcome.fill_walk(response)

    def _on_walk_goal_execute(self, goal_handle) -> PlanWalkAction.Result:
        def feedback(job: _Job) -> None:
            w = job.walk
            if w is None:  # the walk's first step is not being planned yet (its request checked): nothing to say
                return
            fb = PlanWalkAction.Feedback(stage=job.stage, elapsed=time.monotonic() - job.started)
            fb.step, fb.total, fb.kind = int(w.step), int(w.total), str(w.kind)
            self._solver_feedback(fb, job.progress)
            goal_handle.publish_feedback(fb)

        outcome = self._serve(goal_handle.request, threading.Event(), feedback,
                              lambda: goal_handle.is_cancel_requested, what="plan_walk")
        return self._finish_goal(goal_handle, outcome, outcome.fill_walk(PlanWalkAction.Result()))

    def _measured_start(self, request) -> ModelState | None:
        """A PlanWalk request's measured state (its own fields, or with use_measured_state the latest JointState and
        Odometry), validated and converted (core.state; stale, inconsistent, ...: InvalidRequestError), or None."""
        use_latest = bool(getattr(request, "use_measured_state", False))
        names = list(getattr(request, "measured_joint_names", []) or [])
        if not use_latest and not names:
            return None
        if len(request.start_state):
            raise InvalidRequestError("start_state", "a measured state and a start_state exclude each other")
        stamp = None
        if use_latest:
            joints, odom = self._measured.get("joints"), self._measured.get("odometry")
            if joints is None or odom is None:
                missing = [t for t, m in ((self._param("measured_joint_states_topic"), joints),
                                          (self._param("measured_odometry_topic"), odom)) if m is None]
                raise InvalidRequestError("use_measured_state", f"nothing received yet on {', '.join(missing)}")
            o = odom.pose.pose.orientation
            pitch = math.asin(max(-1.0, min(1.0, 2.0 * (o.w * o.y - o.z * o.x))))
            v, w = odom.twist.twist.linear, odom.twist.twist.angular
            vx, vz = v.x, v.z
            if odom.child_frame_id:  # REP 105: the twist is in the body frame; the planner reads the world's
                vx, vz = math.cos(pitch) * v.x + math.sin(pitch) * v.z, -math.sin(pitch) * v.x + math.cos(pitch) * v.z
            base = BaseState(odom.pose.pose.position.x, odom.pose.pose.position.z, pitch, vx, vz, w.y)
            stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in (joints, odom)]
            stamp = min(stamps)
            names, position, velocity = list(joints.name), list(joints.position), list(joints.velocity)
        else:
            values = list(request.measured_base)
            if len(values) != len(BASE_FIELDS):
                raise InvalidRequestError("measured_base", f"{len(BASE_FIELDS)} values {BASE_FIELDS} expected, got "
                                                           f"{len(values)}")
            base = BaseState(*(float(x) for x in values))
            position, velocity = list(request.measured_position), list(request.measured_velocity)
            t = request.measured_stamp
            stamp = t.sec + 1e-9 * t.nanosec if (t.sec or t.nanosec) else None
        state = MeasuredState(tuple(names), tuple(float(x) for x in position), tuple(float(x) for x in velocity),
                              base, str(request.measured_stance), stamp)
        now = self.get_clock().now().nanoseconds * 1e-9
        tol = StateTolerances(max_age_s=float(self._param("measured_state_max_age_s")))
        return to_model_state(state, self.planner.robot, tol, now_s=now, joint_names=tuple(self._param("joint_names")))

    def _walk_knobs(self, request, measured: ModelState | None = None) -> tuple[WalkRequest, float]:
        """A PlanWalk request as the core's WalkRequest with the node's defaults filled in, checked before any
        solve (a bad segment named by its index and field: segments[2].speed_m_s); a measured state: start
        "walking" from it."""
        rate = self._rate(request, "walk_sample_rate_hz")
        walk = WalkRequest(
            gait_type=request.gait_type,
            segments=tuple(WalkSegment(float(g.speed), float(g.step_length), int(g.steps)) for g in request.segments),
            start="walking" if measured else request.start or "standing", end=request.end or "standing",
            start_state=measured.start_state if measured else
            tuple(float(v) for v in request.start_state) if len(request.start_state) else None,
            weight=float(request.weight) if request.use_weight else float(self._param("weight")),
            clearance_height_m=(float(request.clearance) if request.clearance != 0.0
                                else float(self._param("clearance_height_m"))),
            profile=request.profile or str(self._param("profile")), grid_tolerance=float(request.grid_tolerance))
        checked = validate_walk(walk, self.planner.params)
        for i, seg in enumerate(checked.segments):
            try:
                validate_sample_rate(rate, seg.step_length_m / seg.speed_m_s)
            except InvalidRequestError as exc:
                raise InvalidRequestError("sample_rate", f"segments[{i}]: {exc.reason}") from None
        points = rate * sum(seg.steps * seg.step_length_m / seg.speed_m_s for seg in checked.segments)
        if points > MAX_WALK_POINTS:
            raise InvalidRequestError("segments", f"the periodic steps alone are {points:.0f} trajectory points at "
                                      f"{rate:g} Hz; at most {MAX_WALK_POINTS} (fewer steps or a lower sample_rate)")
        return checked, rate

    def walk_jtc_config(self, end: str) -> JtcConfig:
        """A walk's trajectory is checked with JTC's default end rule: a walk that ends standing ends at rest."""
        return replace(self.jtc_config(), allow_nonzero_velocity_at_trajectory_end=end == "walking")

    def _walk_progress(self, job: _Job, stream: _WalkStream | None = None):
        def on_progress(w: WalkProgress) -> None:
            if stream is not None and w.solver is None:  # the walk's next step starts (not a solver iteration)
                stream.flush()  # it may take time: a held prefix goes out first
            job.walk = w
            if w.solver is None:  # a new step: its NLP is built (or taken from the library) first
                job.stage, job.progress = "building", None
            else:
                job.stage, job.progress = "solving", w.solver
        return on_progress

    def _plan_walk(self, request, job: _Job) -> WalkOutcome:
        """Plan, convert, check, record and publish a walk (the worker thread; the core lock is held)."""
        received = self.get_clock().now().to_msg()
        measured = self._measured_start(request)
        walk_request, rate = self._walk_knobs(request, measured)
        leg = measured.support_leg if measured else str(self._param("first_support_leg"))
        segments = ", ".join(f"{g.speed_m_s:g} m/s x {g.step_length_m:g} m x {g.steps}" for g in walk_request.segments)
        self.get_logger().info(f"planning a {walk_request.gait_type} walk ({walk_request.profile} profile): "
                               f"{walk_request.start}, {segments}, {walk_request.end}")

        frame, names, content = str(self._param("frame_id")), list(self._param("joint_names")), self._content()
        pool = _TrackedPool(self.walk_pool) if self.walk_pool is not None else None
        stream = self._walk_stream(job, walk_request, rate, leg, frame, names, content)
        stream.hold = (lambda: not pool.solving()) if pool is not None else (lambda: True)

        def periodic(r: PlanRequest) -> tuple[GaitPlan, str]:
            stream.flush()  # a periodic step may be planned here
            found = plan_with_library(self.planner, self.library, r, progress=self._progress(job), cancel=job.cancel,
                                      predictor=bool(self._param("library_predictor")))
            return found.plan, found.answer_path

        walk = plan_walk(self.planner, walk_request, periodic=periodic, progress=self._walk_progress(job, stream),
                         cancel=job.cancel, pool=pool, on_steps=stream,
                         stored=library_steps(self.planner, self.library, walk_request))
        stream.flush()
        job.trim_memory = not all(s.answer_path in ("restored", "stored") for s in walk.steps)
        job.stage = "verifying"
        streamed = stream.whole(walk.steps)  # the last chunk was the whole walk: its samples and message
        samples, trajectory, zmp, metrics, resolved = conversions.walk_messages(
            walk, rate, names, leg, frame, self.planner.params.friction_coefficient, content,
            sampled=streamed)
        trajectory.header.stamp = Time().to_msg()
        resolved.header.stamp = received
        problems = trajectory_problems(trajectory, self.walk_jtc_config(walk_request.end))
        if problems:
            raise VerificationError("walk trajectory fails joint_trajectory_controller's rules: " +
                                    "; ".join(problems[:3]))
        if job.cancel.is_set():
            raise PlanCancelledError(sum(s.plan.solver.iterations for s in walk.steps), time.monotonic() - job.started)
        job.stage = "recording"
        bag_path = ""
        if self._param("record_bags"):
            bag_path = str(record_walk(Path(str(self._param("bag_dir"))), resolved, trajectory, zmp, metrics,
                                       samples, frame, self._topic_names(), abort=self._recording_aborted))
        self._publish(samples, trajectory, zmp, metrics[-1], frame, stream.stamp)
        if stream.stamp is not None and streamed is None:  # the whole walk on the streamed timeline (unless the
            trajectory.header.stamp = stream.stamp          # last chunk was the whole walk already)
            self.walk_stream_pub.publish(trajectory)
            trajectory.header.stamp = Time().to_msg()
        kinds = [s.kind for s in walk.steps]
        t = walk.timings_s
        message = (f"{walk_request.gait_type} walk: {len(kinds)} steps ({', '.join(kinds)}), {walk.duration_s:.2f} s "
                   f"long, planned in {t.get('total_s', math.nan):.1f} s (transient steps "
                   f"{t.get('transient_s', math.nan):.1f} s, periodic {t.get('periodic_s', math.nan):.1f} s)"
                   + (f"; first steps streamed after {stream.first_step_s:.1f} s in {len(stream.chunks)} chunks"
                      if stream.chunks else ""))
        self.get_logger().info(message + (f"; bag {bag_path}" if bag_path else ""))
        self._stats["plans"] += 1
        self._stats["last"] = (PlanningErrorCode.SUCCESS, message, metrics[-1])
        self._publish_diagnostics()
        return WalkOutcome(True, PlanningErrorCode.SUCCESS, message, trajectory, zmp, metrics[-1], bag_path, "walk",
                           step_metrics=metrics, step_kinds=kinds, step_segments=[int(s.segment) for s in walk.steps],
                           end_state=list(walk.end_state or ()), step_answer_paths=[s.answer_path for s in walk.steps])

    def _walk_stream(self, job: _Job, walk_request: WalkRequest, rate: float, leg: str, frame: str,
                     names: list[str], content: conversions.TrajectoryContent) -> _WalkStream:
        """plan_walk's on_steps: each time the walk's leading planned steps grow, they go out on ~/walk_stream (and
        the controller topic) as one trajectory from the walk's start, every chunk with the same header.stamp (the
        first chunk's publication + STREAM_LEAD_S): a joint_trajectory_controller receiving the next chunk keeps
        its timeline, the points it has already run are the same. Chunks but the last end moving: the controller
        needs allow_nonzero_velocity_at_trajectory_end true (docs/benchmark.md, Walks through the node). A prefix
        that the walk's next steps follow at once (taken from the store) waits for them (_WalkStream)."""
        out = _WalkStream()
        config = replace(self.walk_jtc_config(walk_request.end), allow_nonzero_velocity_at_trajectory_end=True)

        def send(prefix) -> None:
            if job.cancel.is_set():
                return
            samples = concatenate_steps([s.plan for s in prefix], rate, names, leg)
            chunk = conversions.joint_trajectory(samples, frame, content)
            problems = trajectory_problems(chunk, config)
            if problems:
                self.get_logger().warning("walk stream: chunk not sent: " + "; ".join(problems[:3]))
                return
            now = self.get_clock().now()
            if out.stamp is None:
                out.start_ns = now.nanoseconds + int(STREAM_LEAD_S * 1e9)
                out.stamp = Time(nanoseconds=out.start_ns).to_msg()
                out.first_step_s = time.monotonic() - job.started
            slack = (out.start_ns - now.nanoseconds) * 1e-9 + out.duration_s  # before the last chunk runs out
            chunk.header.stamp = out.stamp
            self.walk_stream_pub.publish(chunk)
            if self.controller_pub is not None:
                self.controller_pub.publish(chunk)
            out.last = (list(prefix), samples, chunk)
            out.duration_s = float(samples.t[-1])
            out.chunks.append((time.monotonic() - job.started, len(prefix), out.duration_s, slack))
            self.get_logger().info(f"walk stream: steps 1-{len(prefix)} ({out.duration_s:.2f} s of walk) out "
                                   f"{out.chunks[-1][0]:.2f} s after the goal, {slack:.2f} s before the previous "
                                   "chunk ran out")

        out.callback = send
        return out
