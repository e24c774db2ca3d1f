"""biped_planner_node: a thin ROS 2 adapter over the planning core.

Service ~/plan_gait (biped_planner_interfaces/srv/PlanGait). Publishes ~/joint_trajectory, ~/zmp and
~/metrics (reliable + transient_local, depth 1) and robot_description (the URDF, latched), and records every
successful plan as a rosbag2 MCAP bag. Concurrency policy: one solve at a time; a request that arrives
while another is being solved is answered at once with error_code BUSY. The executor is multi-threaded,
so parameter services and BUSY answers are served during a solve.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import rclpy
from biped_planner_interfaces.msg import GaitMetrics, PlanningErrorCode, ZmpTrajectory
from biped_planner_interfaces.srv import PlanGait
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from ..config import load_planner
from ..errors import (
    InvalidRequestError,
    PlannerError,
    SolverFailedError,
    SolverTimeoutError,
    UnreachableRequestError,
    VerificationError,
)
from ..planner import Planner
from ..request import PlanRequest
from ..urdf import DEFAULT_JOINT_NAMES, make_urdf
from . import conversions
from .bag import BagError
from .recording import record_plan

LATCHED = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
MAX_SAMPLE_RATE_HZ = 1000.0
MAX_STEPS = 50
ERROR_CODES = {
    UnreachableRequestError: PlanningErrorCode.UNREACHABLE,
    InvalidRequestError: PlanningErrorCode.INVALID_REQUEST,
    SolverTimeoutError: PlanningErrorCode.TIMEOUT,
    SolverFailedError: PlanningErrorCode.SOLVER_FAILED,
    VerificationError: PlanningErrorCode.VERIFICATION_FAILED,
}


def _float_param(description: str, lo: float, hi: float, read_only: bool = False) -> ParameterDescriptor:
    return ParameterDescriptor(description=description, read_only=read_only,
                               floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi, step=0.0)])


def _int_param(description: str, lo: int, hi: int, read_only: bool = False) -> ParameterDescriptor:
    return ParameterDescriptor(description=description, read_only=read_only,
                               integer_range=[IntegerRange(from_value=lo, to_value=hi, step=1)])


class PlannerNode(Node):
    """The planning node. `planner` may be injected (tests); else one is built from the YAML defaults."""

    def __init__(self, planner: Planner | None = None, **kwargs) -> None:
        super().__init__("biped_planner", **kwargs)
        defaults = planner.params if planner else load_planner()
        read_only = {"read_only": True}
        self.declare_parameter("joint_names", list(DEFAULT_JOINT_NAMES), ParameterDescriptor(
            description="trajectory joint names: left hip, knee, ankle, right hip, knee, ankle", **read_only))
        self.declare_parameter("first_support_leg", "left", ParameterDescriptor(
            description="SSP support leg of the first step: left | right"))
        self.declare_parameter("frame_id", "world", ParameterDescriptor(
            description="frame of the ZMP x positions (origin at the first support heel at toe-off)"))
        self.declare_parameter("sample_rate_hz", 100.0, _float_param(
            "trajectory / JointState sample rate (Hz)", 1.0, MAX_SAMPLE_RATE_HZ))
        self.declare_parameter("num_steps", 1, _int_param("steps emitted per plan (legs swap each step)", 1, MAX_STEPS))
        self.declare_parameter("weight", defaults.weight, _float_param("default w of eq. 32", 0.0, 1.0))
        self.declare_parameter("clearance_height_m", defaults.clearance_height_m, _float_param(
            "default swing clearance h of eq. 26 (m)", *defaults.reachable_clearance_height_m))
        self.declare_parameter("max_solve_time_s", defaults.solver.max_wall_time_s, _float_param(
            "IPOPT wall-time limit per solve (s), read at start-up", 0.001, 3600.0, read_only=True))
        self.declare_parameter("max_iterations", defaults.solver.max_iter, _int_param(
            "IPOPT iteration limit per solve, read at start-up", 1, 100000, read_only=True))
        self.declare_parameter("intervals_per_phase", defaults.intervals_per_phase, _int_param(
            "Hermite-Simpson intervals per phase, read at start-up", 2, 200, read_only=True))
        self.declare_parameter("record_bags", True, ParameterDescriptor(description="record every plan as a bag"))
        self.declare_parameter("bag_dir", "bags", ParameterDescriptor(description="folder the bags land in"))
        self.declare_parameter("warm_up", True, ParameterDescriptor(
            description="build both gaits' NLPs at start-up, in the background", **read_only))

        ipopt = {"ipopt.max_wall_time": float(self._param("max_solve_time_s")),
                 "ipopt.max_iter": int(self._param("max_iterations"))}
        if planner is None:
            params = defaults.with_overrides(intervals_per_phase=int(self._param("intervals_per_phase")))
            planner = Planner(params=params, ipopt_options=ipopt)
        self.planner = planner
        self._solve_lock = threading.Lock()
        group = ReentrantCallbackGroup()
        self.trajectory_pub = self.create_publisher(JointTrajectory, "~/joint_trajectory", LATCHED)
        self.zmp_pub = self.create_publisher(ZmpTrajectory, "~/zmp", LATCHED)
        self.metrics_pub = self.create_publisher(GaitMetrics, "~/metrics", LATCHED)
        self.description_pub = self.create_publisher(String, "robot_description", LATCHED)
        self.description_pub.publish(String(data=make_urdf(self.planner.robot, tuple(self._param("joint_names")))))
        self.service = self.create_service(PlanGait, "~/plan_gait", self._on_plan_gait, callback_group=group)
        if self._param("warm_up"):
            threading.Thread(target=self._warm_up, name="nlp_warm_up", daemon=True).start()
        self.get_logger().info(f"ready: service {self.resolve_service_name('~/plan_gait')} "
                               "(one solve at a time, BUSY otherwise)")

    def _param(self, name: str):
        return self.get_parameter(name).value

    def _warm_up(self) -> None:
        t0 = time.perf_counter()
        self.planner.warm_up()
        self.get_logger().info(f"NLPs of both gaits built in {time.perf_counter() - t0:.1f} s")

    # --- service --------------------------------------------------------------------------------
    def _on_plan_gait(self, request: PlanGait.Request, response: PlanGait.Response) -> PlanGait.Response:
        if not self._solve_lock.acquire(blocking=False):
            return self._fail(response, PlanningErrorCode.BUSY, "another plan is being solved; try again")
        try:
            return self._plan(request, response)
        except PlannerError as exc:
            code = next((c for cls, c in ERROR_CODES.items() if isinstance(exc, cls)), PlanningErrorCode.INTERNAL_ERROR)
            return self._fail(response, code, str(exc))
        except BagError as exc:
            return self._fail(response, PlanningErrorCode.RECORDING_FAILED, f"plan not recorded, not published: {exc}")
        except Exception as exc:  # keep serving whatever happens  # noqa: BLE001
            self.get_logger().error(f"internal error: {exc!r}")
            return self._fail(response, PlanningErrorCode.INTERNAL_ERROR, f"internal error: {exc!r}")
        finally:
            self._solve_lock.release()

    def _fail(self, response: PlanGait.Response, code: int, message: str) -> PlanGait.Response:
        response.success = False
        response.error_code.val = code
        response.message = message
        self.get_logger().warning(f"plan_gait refused (code {code}): {message}")
        return response

    def _knobs(self, request: PlanGait.Request) -> tuple[PlanRequest, int, float]:
        rate = float(request.sample_rate) if request.sample_rate != 0.0 else float(self._param("sample_rate_hz"))
        if not math.isfinite(rate) or not 0.0 < rate <= MAX_SAMPLE_RATE_HZ:
            raise InvalidRequestError("sample_rate", f"must lie in (0, {MAX_SAMPLE_RATE_HZ:g}] Hz, got {rate:g}")
        steps = int(request.num_steps) or int(self._param("num_steps"))
        if not 1 <= steps <= MAX_STEPS:
            raise InvalidRequestError("num_steps", f"must lie in [1, {MAX_STEPS}], got {steps}")
        plan_request = PlanRequest(
            gait_type=request.gait_type, speed_m_s=request.speed, step_length_m=request.step_length,
            weight=request.weight if request.use_weight else float(self._param("weight")),
            clearance_height_m=(request.clearance if request.clearance != 0.0
                                else float(self._param("clearance_height_m"))),
            guess=request.initial_guess or "default", seed=int(request.seed))
        return plan_request, steps, rate

    def _plan(self, request: PlanGait.Request, response: PlanGait.Response) -> PlanGait.Response:
        received = self.get_clock().now().to_msg()
        plan_request, steps, rate = self._knobs(request)
        plan = self.planner.plan(plan_request)
        frame = str(self._param("frame_id"))
        samples, trajectory, zmp, metrics, resolved = conversions.plan_messages(
            plan, steps, rate, list(self._param("joint_names")), str(self._param("first_support_leg")), frame,
            self.planner.params.friction_coefficient)
        resolved.header.stamp = received
        problems = conversions.trajectory_problems(trajectory)
        if problems:
            raise VerificationError("trajectory fails the controller's rules: " + "; ".join(problems[:3]))
        bag_path = ""
        if self._param("record_bags"):
            bag_path = str(record_plan(Path(str(self._param("bag_dir"))), resolved, trajectory, zmp, metrics,
                                       samples, frame, self._topic_names()))
        # Publish only a complete, verified, recorded plan.
        self.trajectory_pub.publish(trajectory)
        self.zmp_pub.publish(zmp)
        self.metrics_pub.publish(metrics)
        response.success = True
        response.error_code.val = PlanningErrorCode.SUCCESS
        response.message = (f"{plan.gait.name}: {plan.solver.iterations} iterations, {plan.solver.solve_time_s:.2f} s, "
                            f"energy {plan.metrics['energy_j']:.2f} J, "
                            f"transition margin {plan.metrics['transition_margin_m']:.4f} m")
        response.trajectory, response.zmp, response.metrics, response.bag_path = trajectory, zmp, metrics, bag_path
        self.get_logger().info(response.message + (f"; bag {bag_path}" if bag_path else ""))
        return response

    def _topic_names(self) -> dict[str, str]:
        return {"request": self.resolve_topic_name("~/plan_request"), "trajectory": self.trajectory_pub.topic_name,
                "zmp": self.zmp_pub.topic_name, "metrics": self.metrics_pub.topic_name,
                "base_pose": self.resolve_topic_name("~/base_pose")}


def main(args: list[str] | None = None) -> None:
    rclpy.init(args=args)
    node = PlannerNode()
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == "__main__":
    main()
