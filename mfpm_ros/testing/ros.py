"""The ROS side of a topic-level test: a private domain, this process's rclpy endpoint on it, and
child processes on it (real rclpy, real DDS, separate processes on localhost)."""
from __future__ import annotations

import atexit
import contextlib
import os
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from mfpm_ros.ros.processes import Child, environment

RCLPY_MISSING = (
    "mfpm_ros.testing needs rclpy (ROS 2 Jazzy): source /opt/ros/jazzy/setup.bash, or install the "
    "ROS 2 wheels into this environment (`make venv` in the mfpm_ros checkout)")


class RclpyMissing(RuntimeError):
    """rclpy cannot be imported here; the message says what to install."""


def require_rclpy() -> None:
    """Raises RclpyMissing (one line: what is missing and how to get it) without rclpy."""
    try:
        import rclpy  # noqa: F401
    except ImportError as error:
        raise RclpyMissing(f"{RCLPY_MISSING} (import rclpy: {error})") from None


def wait_until(predicate: Callable[[], Any], timeout_s: float, what: str, poll_s: float = 0.02) -> Any:
    """Polls `predicate` until it returns something truthy and returns that; raises TimeoutError
    naming `what`. The timeout only bounds a broken run: nothing is asserted about time."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout_s:.1f} s waiting for {what}")
        time.sleep(poll_s)


# Every child started here: they run in sessions of their own (a Ctrl-C in the terminal reaches
# them only through stop()), and stop_all() at the end of the session, or at exit, ends any that
# a failing or interrupted test left behind.
STARTED: list["RosProcess"] = []


def stop_all() -> None:
    for process in STARTED:
        if process.running():
            process.stop(timeout_s=5.0)


atexit.register(stop_all)


class RosProcess(Child):
    """A command run as a child on `domain_id` (private, localhost-only discovery), its output in
    a log file of its own (so no pipe fills up)."""

    def __init__(self, command: Sequence[str], domain_id: int, *, cwd: Path | None = None,
                 env: dict[str, str] | None = None, name: str | None = None) -> None:
        log_dir = Path(tempfile.mkdtemp(prefix="mfpm_proc_"))
        super().__init__(name or Path(command[0]).name, list(command),
                         environment(domain_id, env), log_dir, cwd=cwd)
        STARTED.append(self)


class RosEndpoint:
    """This process's side of the test: an rclpy context and node of its own on the test's
    domain, spun in a background thread (subscriptions fill lists as messages arrive)."""

    def __init__(self, domain_id: int, name: str = "mfpm_test") -> None:
        require_rclpy()
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        # rclpy reads the discovery range from the environment, as a child does.
        os.environ.update({k: v for k, v in environment(domain_id).items() if k.startswith("ROS_")})
        os.environ.pop("ROS_LOCALHOST_ONLY", None)
        self.domain_id = domain_id
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        # `paused()` holds the spinner between two rounds, so another thread can close what a
        # callback writes to.
        self._pause = threading.Condition()
        self._holds = 0
        self._idle = False
        self._thread = threading.Thread(target=self._spin, name="mfpm_test_spin", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            while self.context.ok():
                with self._pause:
                    while self._holds:
                        self._idle = True
                        self._pause.notify_all()
                        self._pause.wait(0.1)
                    self._idle = False
                self.executor.spin_once(timeout_sec=0.05)
        except (ExternalShutdownException, RuntimeError):
            pass  # the context went down while spinning: normal at close()
        finally:
            with self._pause:
                self._idle = True
                self._pause.notify_all()

    @contextlib.contextmanager
    def paused(self):
        """No callback of this endpoint runs inside this block."""
        with self._pause:
            self._holds += 1
            while not self._idle:
                self._pause.wait(0.1)
        try:
            yield
        finally:
            with self._pause:
                self._holds -= 1
                self._pause.notify_all()

    def collect(self, topic: str, msg_type: type, *, qos: Any = 100, raw: bool = False) -> list:
        """Subscribes and returns the (growing) list of received messages."""
        received: list = []
        self.node.create_subscription(msg_type, topic, received.append, qos, raw=raw)
        return received

    def publisher(self, topic: str, msg_type: type, qos: Any = 100):
        return self.node.create_publisher(msg_type, topic, qos)

    def wait_for_subscribers(self, publisher, count: int = 1, timeout_s: float = 30.0) -> None:
        """Until `count` subscriptions are matched with `publisher` (DDS, not just the graph)."""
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
