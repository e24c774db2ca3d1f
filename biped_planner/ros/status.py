"""The node's status: /diagnostics (the last outcome, plans served, state) and the preview (the last plan's
/joint_states and base pose in a loop at real time). A part of PlannerNode (ros/node.py), kept apart by job."""

from __future__ import annotations

import time

from biped_planner_interfaces.msg import PlanningErrorCode
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from ..bags.streams import base_pose, joint_state
from . import conversions

PREVIEW_PERIOD_S = 0.02


class StatusPublishing:
    """PlannerNode's diagnostics and preview (uses its publishers, parameters, stats and last samples)."""

    def _update_preview(self) -> None:
        on = bool(self._param("preview"))
        if on and self._preview_timer is None:
            self._preview_t0 = time.monotonic()
            self._preview_timer = self.create_timer(PREVIEW_PERIOD_S, self._preview_tick)
        elif not on and self._preview_timer is not None:
            self.destroy_timer(self._preview_timer)
            self._preview_timer = None

    def _preview_tick(self) -> None:
        """Publish the last plan's sample for the current wall time, looping at real time."""
        samples = self._last_samples
        if samples is None or len(samples.t) == 0:
            return
        dt = float(samples.t[1] - samples.t[0]) if len(samples.t) > 1 else 1.0
        loop = float(samples.t[-1]) + dt
        i = min(int(((time.monotonic() - self._preview_t0) % loop) / dt), len(samples.t) - 1)
        now_ns = self.get_clock().now().nanoseconds
        self.preview_states_pub.publish(joint_state(samples, i, now_ns))
        self.preview_pose_pub.publish(base_pose(samples, i, now_ns, str(self._param("frame_id"))))

    def _publish_diagnostics(self) -> None:
        status = DiagnosticStatus(name=f"{self.get_fully_qualified_name()}: planner",
                                  hardware_id=self.get_fully_qualified_name())
        last = self._stats["last"]
        values = {"plans_served": self._stats["plans"], "requests_refused": self._stats["refused"],
                  "state": "solving" if self._solve_lock.locked() else "idle",
                  "library": f"{self.library.path}, {len(self.library)} plans" if self.library else "none"}
        if last is None:
            status.level, status.message = DiagnosticStatus.OK, "no plan yet"
        else:
            code, message, metrics = last
            status.level = DiagnosticStatus.OK if code in (PlanningErrorCode.SUCCESS, PlanningErrorCode.BUSY,
                                                           PlanningErrorCode.CANCELLED) else DiagnosticStatus.WARN
            status.message = f"last request: {conversions.CODE_NAMES.get(code, code)}"
            values["last_code"], values["last_message"] = conversions.CODE_NAMES.get(code, code), message
            if metrics is not None:
                values.update(last_solver_status=metrics.solver_status, last_iterations=metrics.iterations,
                              last_solve_time_s=f"{metrics.solve_time:.3f}",
                              last_intervals_per_phase=list(metrics.intervals_per_phase))
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diagnostics_pub.publish(msg)
