"""What the action clients of the CLI (`call`, `call-walk`) share: waiting for a goal's result."""

from __future__ import annotations

import sys
import time

EXIT_TIMEOUT = 4
EXIT_INTERRUPTED = 130


def wait_for_result(node, handle, result, t0: float, timeout_s: float) -> int | None:
    """Spin `node` until the goal's `result` future is done: None then; on timeout (timeout_s after t0, a
    time.monotonic()) or Ctrl-C, cancel the goal and return the exit status (4, or 130 if no answer came)."""
    import rclpy

    try:
        while not result.done():
            rclpy.spin_once(node, timeout_sec=0.1)
            if time.monotonic() - t0 > timeout_s:
                print(f"\nerror: no answer within {timeout_s:.0f} s; cancelling", file=sys.stderr)
                handle.cancel_goal_async()
                rclpy.spin_until_future_complete(node, result, timeout_sec=2.0)
                return EXIT_TIMEOUT
    except KeyboardInterrupt:
        print("\ncancelling ...", file=sys.stderr)
        handle.cancel_goal_async()
        rclpy.spin_until_future_complete(node, result, timeout_sec=2.0)
        if not result.done():
            return EXIT_INTERRUPTED
    return None
