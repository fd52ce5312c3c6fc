"""Shared fixtures, and the suite's one rule about skips: a test that cannot run here is a defect,
so every skip fails the run, except a test marked ``shared_data`` whose public data (``../shared``)
is absent on a user's clone; in CI (``CI`` set) that is a failure too (see shared_data.py)."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ros_harness  # noqa: E402
import shared_data  # noqa: E402
from ros_harness import DomainLease, RosProcess, TestNode  # noqa: E402


def pytest_configure(config):
    config.addinivalue_line(
        "markers", f"{shared_data.MARKER}(*paths): needs public data from ../shared (paths "
        "relative to it; cmu/... = CMU_BVH_DIR); not run on a clone without it, a failure in CI")


def pytest_runtest_setup(item):
    marker = item.get_closest_marker(shared_data.MARKER)
    if marker is None:
        return
    absent = shared_data.missing(marker.args)
    if absent:
        reason = (f"needs {', '.join(map(str, absent))}: public data outside the project "
                  "(../shared beside the repository; MFPM_SHARED_DIR or CMU_BVH_DIR to point "
                  "elsewhere)")
        if shared_data.in_ci():
            pytest.fail(f"CI has ../shared, but {reason}", pytrace=False)
        pytest.skip(reason)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    allowed = item.get_closest_marker(shared_data.MARKER) is not None and not shared_data.in_ci()
    if report.skipped and not allowed and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome = "failed"
        report.longrepr = f"a skipped test is a failure in this suite: {reason}"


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
