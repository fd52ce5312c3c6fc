"""The suite's one rule about skips: a test that cannot run here is a defect, so every skip fails
the run, except a test marked ``shared_data`` whose public data (``../shared``) is absent on a
user's clone; in CI (``CI`` set) that is a failure too (see shared_data.py).

The ROS fixtures (ros_domain, ros_endpoint, ros_process, mfpm_node, play_bag, record) are the
package's own pytest plugin, mfpm_ros.testing, the one a user's CI gets: named here as well, so
the suite also runs from a checkout that is not installed (an installed one loads it through its
entry point, under the same name, once).
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import shared_data  # noqa: E402

pytest_plugins = ("mfpm_ros.testing.plugin",)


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
