"""Child processes on a private ROS domain: mfpm_node, mfpm_play, mfpm_record (or any command),
each with its output in a log file, always stopped cleanly at the end.

The demo and the soak use `LiveRun`; `mfpm_ros.testing` (the pytest fixtures) uses `Child` and
`DomainLease` directly. A domain is leased with a lock file per ROS_DOMAIN_ID in the temp
directory, so a demo, a soak and any number of test runs on one machine never hear each other.
"""
from __future__ import annotations

import fcntl
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

# Domain ids 1..101 keep DDS port numbers (7400 + 250 * id) inside the usable range.
DOMAIN_IDS = range(1, 102)
NODE_OUTPUTS = ("/mfpm/joints", "/mfpm/smpl", "/mfpm/markers", "/diagnostics")


class LiveRunError(RuntimeError):
    """A child died or did not get ready; the message carries the end of its log."""


def find_bag(name: str) -> Path:
    """A committed bag: bags/ of the source tree, else share/mfpm_ros/bags of the install."""
    here = Path(__file__).resolve().parents[2] / "bags" / name
    if here.is_file():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory

        installed = Path(get_package_share_directory("mfpm_ros")) / "bags" / name
        if installed.is_file():
            return installed
    except (ImportError, LookupError, ValueError):
        pass
    return Path(sys.prefix) / "share" / "mfpm_ros" / "bags" / name


class DomainLease:
    """A ROS_DOMAIN_ID no other run on this machine holds (an flock on its lock file, released
    with `release()` or when the process ends, however it ends)."""

    def __init__(self) -> None:
        ids = list(DOMAIN_IDS)
        start = os.getpid() % len(ids)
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
        raise LiveRunError("every ROS domain id 1..101 is in use by another run")

    def release(self) -> None:
        self._handle.close()


def environment(domain_id: int, base: dict[str, str] | None = None) -> dict[str, str]:
    """`base` (default: this process's environment) on a private, localhost-only domain."""
    env = dict(os.environ if base is None else base)
    env.update(ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1", RCUTILS_LOGGING_BUFFERED_STREAM="0",
               RCUTILS_COLORIZED_OUTPUT="0")
    env.pop("ROS_LOCALHOST_ONLY", None)
    return env


class Child:
    """One child process, its stdout+stderr in `log_path`."""

    def __init__(self, name: str, command: list[str], env: dict[str, str], log_dir: Path,
                 cwd: Path | None = None) -> None:
        self.name, self.command = name, command
        self.log_path = Path(log_dir) / f"{name}.log"
        self._log = open(self.log_path, "wb")
        self.process = subprocess.Popen(command, env=env, cwd=cwd, stdout=self._log,
                                        stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                        start_new_session=True)

    @property
    def pid(self) -> int:
        return self.process.pid

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def running(self) -> bool:
        return self.process.poll() is None

    def check(self) -> None:
        if not self.running():
            raise LiveRunError(f"{self.name} exited with {self.process.returncode}:\n"
                               f"{self.output()[-3000:]}")

    def wait_for(self, text: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while text not in self.output():
            self.check()
            if time.monotonic() > deadline:
                raise LiveRunError(f"{self.name}: no '{text}' after {timeout_s:.0f} s:\n"
                                   f"{self.output()[-3000:]}")
            time.sleep(0.1)

    def __enter__(self) -> "Child":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def wait(self, timeout_s: float) -> int:
        try:
            return self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            raise LiveRunError(f"{self.name} still running after {timeout_s:.0f} s:\n"
                               f"{self.output()[-3000:]}") from None

    def stop(self, first_signal: int = signal.SIGINT, timeout_s: float = 20.0) -> int:
        """`first_signal` (SIGINT: each tool's clean shutdown), then SIGTERM, then SIGKILL;
        returns the exit code."""
        for sig, wait_s in ((first_signal, timeout_s), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
            if self.process.poll() is not None:
                break
            try:
                self.process.send_signal(sig)
                self.process.wait(wait_s)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                continue
        self._log.close()
        return self.process.wait()


class LiveRun:
    """Context manager: a private domain and the children started in it, stopped in reverse."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = Path(log_dir)
        self.children: list[Child] = []

    def __enter__(self) -> "LiveRun":
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.lease = DomainLease()
        self.env = environment(self.lease.domain_id)
        return self

    def start(self, name: str, command: list[str]) -> Child:
        child = Child(name, command, self.env, self.log_dir)
        self.children.append(child)
        return child

    def stop_all(self) -> None:
        for child in reversed(self.children):
            child.stop()

    def __exit__(self, *exc) -> None:
        try:
            self.stop_all()
        finally:
            self.lease.release()


def python_module(module: str, *args: str) -> list[str]:
    return [sys.executable, "-m", module, *args]


def node_command(parameters: dict, *, namespace: str = "", ros_args: Sequence[str] = ()) -> list[str]:
    """mfpm_node with `-p name:=value` for each parameter; in `namespace` (its /diagnostics
    remapped into the namespace, so several nodes on one domain never mix their counters);
    `ros_args` go first after --ros-args (a --params-file there is overridden by the -p values)."""
    command = python_module("mfpm_ros.ros.node", "--ros-args", *ros_args)
    if namespace:
        command += ["-r", f"__ns:={namespace}", "-r", f"/diagnostics:={namespace}/diagnostics"]
    for name, value in parameters.items():
        command += ["-p", f"{name}:={parameter_text(value)}"]
    return command


def parameter_text(value) -> str:
    """A parameter value as `--ros-args -p` reads it (YAML): true/false, '' for an empty string."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return value if value else "''"
    return repr(value)


def play_command(bag: Path, *args: str) -> list[str]:
    return python_module("mfpm_ros.bags.play_record", "play", str(bag), *args)


def record_command(out: Path, *args: str) -> list[str]:
    return python_module("mfpm_ros.bags.play_record", "record", str(out), *args)


def published_counts(player_log: str) -> dict[str, int]:
    """Per-topic counts from mfpm_play's last 'published N messages (topic n, ...)' line."""
    lines = [line for line in player_log.splitlines() if "published" in line and "messages" in line]
    if not lines:
        return {}
    inside = re.search(r"\((.*)\)", lines[-1])
    counts = {}
    for part in (inside.group(1).split(", ") if inside else []):
        topic, _, n = part.rpartition(" ")
        if n.isdigit():
            counts[topic] = int(n)
    return counts
