"""Shared fixtures. With CI=true a skipped test fails the run: a missing dependency must never
pass silently in CI."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ros_harness  # noqa: E402
from ros_harness import DomainLease, RosProcess, TestNode  # noqa: E402


@pytest.fixture(scope="session")
def ros_domain():
    """A ROS_DOMAIN_ID of this test run's own, localhost-only discovery."""
    lease = DomainLease()
    yield lease.domain_id
    lease.release()


@pytest.fixture
def ros_node(ros_domain):
    """An rclpy node in the test process on the private domain, spun in a thread."""
    node = TestNode(ros_domain)
    yield node
    node.close()


@pytest.fixture
def ros_process(ros_domain):
    """Factory: `ros_process([cmd...])` starts a child on the test domain; all are stopped at
    the end of the test, and the output of any that died is shown."""
    started: list[RosProcess] = []

    def start(command, **kwargs) -> RosProcess:
        process = RosProcess(command, ros_domain, **kwargs)
        started.append(process)
        return process

    yield start
    for process in started:
        code = process.stop()
        if code not in (0, -2, 130):  # clean exit, or interrupted before it installed handlers
            print(f"--- {process.command} exited {code}:\n{process.output()[-4000:]}")


def pytest_sessionfinish(session, exitstatus):
    ros_harness.stop_all()
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        reporter = session.config.pluginmanager.get_plugin("terminalreporter")
        skipped = len(reporter.stats.get("skipped", [])) if reporter else 0
        if skipped and exitstatus == 0:
            reporter.write_line(f"CI: {skipped} test(s) skipped; a skip is a failure in CI.", red=True)
            session.exitstatus = 1
