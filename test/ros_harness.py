"""Topic-level test harness: real rclpy, real DDS, separate processes on localhost.

Each test run takes a ROS domain of its own (a lock file per domain id) so parallel runs on one
machine never hear each other, and discovery is limited to localhost. `RosProcess` starts a
command (the node, a player, a publisher script), keeps its output in a file and always stops
it; `TestNode` is this process's side: an rclpy context of its own, spun in a thread.
"""
from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
# Domain ids 1..101 keep DDS port numbers (7400 + 250 * id) well inside the usable range.
_DOMAIN_IDS = range(1, 102)


class DomainLease:
    """Holds an exclusive lock on one ROS_DOMAIN_ID for the lifetime of the test session."""

    def __init__(self) -> None:
        start = os.getpid() % len(_DOMAIN_IDS)
        ids = list(_DOMAIN_IDS)
        for domain_id in ids[start:] + ids[:start]:
            path = Path(tempfile.gettempdir()) / f"mfpm_ros_test_domain_{domain_id}.lock"
            handle = open(path, "w")
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                handle.close()
                continue
            self.domain_id, self._handle = domain_id, handle
            return
        raise RuntimeError("every ROS domain id 1..101 is locked by another test run")

    def release(self) -> None:
        self._handle.close()


def ros_environment(domain_id: int, base: dict[str, str] | None = None) -> dict[str, str]:
    """Environment for a child process on the test's private, localhost-only domain."""
    env = dict(os.environ if base is None else base)
    env.update(
        ROS_DOMAIN_ID=str(domain_id),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        PYTHONUNBUFFERED="1",
        RCUTILS_LOGGING_BUFFERED_STREAM="0",
        RCUTILS_COLORIZED_OUTPUT="0",
    )
    env.pop("ROS_LOCALHOST_ONLY", None)  # deprecated in Jazzy; the range above replaces it
    return env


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


class RosProcess:
    """A child process on the test domain; output goes to a file so pipes never fill up."""

    def __init__(self, command: Sequence[str], domain_id: int, *, cwd: Path = REPO,
                 env: dict[str, str] | None = None) -> None:
        self.command = list(command)
        self._log = tempfile.NamedTemporaryFile(prefix="mfpm_proc_", suffix=".log", delete=False)
        self.log_path = Path(self._log.name)
        self.process = subprocess.Popen(
            self.command, cwd=cwd, env=ros_environment(domain_id, env), stdout=self._log,
            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)

    @property
    def pid(self) -> int:
        return self.process.pid

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def running(self) -> bool:
        return self.process.poll() is None

    def assert_running(self) -> None:
        if not self.running():
            raise AssertionError(f"{self.command} exited with {self.process.returncode}:\n{self.output()}")

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 15.0) -> int:
        """SIGINT (a clean ROS shutdown), then SIGTERM, then SIGKILL; returns the exit code."""
        for signal_to_send, wait_s in ((sig, timeout_s), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
            if self.process.poll() is not None:
                break
            try:
                self.process.send_signal(signal_to_send)
            except ProcessLookupError:
                break
            try:
                self.process.wait(wait_s)
            except subprocess.TimeoutExpired:
                continue
        self._log.close()
        return self.process.wait()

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
