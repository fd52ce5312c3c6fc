"""Topic-level test harness: real rclpy, real DDS, separate processes on localhost.

Each test run takes a ROS domain of its own (a lock file per domain id, shared with the demo and
the soak through mfpm_ros.ros.processes) so parallel runs on one machine never hear each other, and
discovery is limited to localhost. `RosProcess` starts a
command (the node, a player, a publisher script), keeps its output in a file and always stops
it; `TestNode` is this process's side: an rclpy context of its own, spun in a thread.
"""
from __future__ import annotations

import atexit
import os
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from mfpm_ros.ros import processes
from mfpm_ros.ros.processes import DomainLease  # noqa: F401  (re-exported for the fixtures)

REPO = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
def ros_environment(domain_id: int, base: dict[str, str] | None = None) -> dict[str, str]:
    """Environment for a child process on the test's private, localhost-only domain."""
    return processes.environment(domain_id, base)


def wait_until(predicate: Callable[[], Any], timeout_s: float, what: str, poll_s: float = 0.02) -> Any:
    """Polls `predicate` until it returns something truthy; raises TimeoutError naming `what`."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout_s:.1f} s waiting for {what}")
        time.sleep(poll_s)


# Every child started by the harness: children run in sessions of their own (so a Ctrl-C in
# the terminal reaches them only through stop()), and stop_all() at the end of the session ends
# any that a failing or interrupted test left behind.
STARTED: list["RosProcess"] = []


def stop_all() -> None:
    for process in STARTED:
        if process.running():
            process.stop(timeout_s=5.0)


atexit.register(stop_all)


class RosProcess(processes.Child):
    """A child process on the test domain (the demo's and soak's process wrapper); its output
    goes to a file so pipes never fill up, and `stop()` always ends it."""

    def __init__(self, command: Sequence[str], domain_id: int, *, cwd: Path = REPO,
                 env: dict[str, str] | None = None) -> None:
        log_dir = tempfile.mkdtemp(prefix="mfpm_proc_")
        super().__init__(Path(command[0]).name, list(command), ros_environment(domain_id, env),
                         Path(log_dir), cwd=cwd)
        STARTED.append(self)

    def assert_running(self) -> None:
        self.check()

    def __enter__(self) -> "RosProcess":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class TestNode:
    """This process's ROS side: its own rclpy context on the test domain, spun in a thread."""

    __test__ = False  # not a pytest test class

    def __init__(self, domain_id: int, name: str = "mfpm_test") -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        os.environ.update({k: v for k, v in ros_environment(domain_id).items()
                           if k.startswith("ROS_")})
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except (ExternalShutdownException, RuntimeError):
            pass  # the context went down while spinning: normal at close()

    def collect(self, topic: str, msg_type: type, *, qos: int = 100, raw: bool = False) -> list:
        """Subscribes and returns the (growing) list of received messages."""
        received: list = []
        self.node.create_subscription(msg_type, topic, received.append, qos, raw=raw)
        return received

    def publisher(self, topic: str, msg_type: type, qos: int = 100):
        return self.node.create_publisher(msg_type, topic, qos)

    def wait_for_subscribers(self, publisher, count: int = 1, timeout_s: float = 30.0) -> None:
        wait_until(lambda: publisher.get_subscription_count() >= count, timeout_s,
                   f"{count} subscriber(s) on {publisher.topic_name}")

    def wait_for_publishers(self, topic: str, count: int = 1, timeout_s: float = 30.0) -> None:
        wait_until(lambda: self.node.count_publishers(topic) >= count, timeout_s,
                   f"{count} publisher(s) on {topic}")

    def close(self) -> None:
        import rclpy

        try:
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            if self.context.ok():
                rclpy.shutdown(context=self.context)
            self._thread.join(timeout=2.0)
