"""mfpm_ros.testing as a user's CI meets it: the example of docs/integration-testing.md, run as
written by a pytest of its own in a directory outside the repository (no conftest.py: the
fixtures come from the `pytest11` entry point in setup.py), passes against bags/demo.mcap; the
same file with a wrong focal length fails on the depth check with a readable message; and the
two, run in parallel (pytest-xdist), get different ROS domains and hear only their own topics.
Without rclpy the plugin costs nothing and a fixture fails with one message.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "integration-testing.md"
GOOD_FOCAL, WRONG_FOCAL = "focal_length_px=900.0", "focal_length_px=1350.0"
# Bounds a broken run only: two nodes fitting 300 frames each on 2 shared cores.
RUN_TIMEOUT_S = 900


def documented_example() -> str:
    """The python block after the doc's `<!-- example: ... -->` marker."""
    text = DOC.read_text()
    match = re.search(r"<!-- example: .*?-->\s*```python\n(.*?)```", text, re.S)
    assert match, f"{DOC} has no marked example"
    return match.group(1)


def entry_point_metadata(where: Path) -> Path:
    """The package metadata setuptools writes from setup.py (what `pip install` or colcon puts
    beside the package: entry_points.txt with the pytest11 entry), in `where`."""
    where.mkdir()
    subprocess.run([sys.executable, "setup.py", "-q", "dist_info", "--output-dir", str(where)],
                   cwd=REPO, check=True, capture_output=True, timeout=300)
    [info] = where.glob("mfpm_ros-*.dist-info")
    assert "mfpm_ros.testing.plugin = mfpm_ros.testing.plugin" in (info / "entry_points.txt").read_text()
    return where


def user_environment(site: Path, *extra: Path) -> dict[str, str]:
    """This environment with the metadata (and `extra`) first on the path; no CI variable, as
    on a user's machine."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(site), *map(str, extra), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.pop("PYTEST_ADDOPTS", None)
    env.pop("PYTEST_XDIST_WORKER", None)
    return env


def run_pytest(directory: Path, env: dict, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "--rootdir",
                           str(directory), *args], cwd=directory, env=env, capture_output=True,
                          text=True, timeout=RUN_TIMEOUT_S)


def test_documented_example_passes_fails_on_a_wrong_focal_length_and_runs_in_parallel(tmp_path):
    example = documented_example()
    assert example.count(GOOD_FOCAL) == 1
    users = tmp_path / "users_repo"
    users.mkdir()
    (users / "test_example.py").write_text(example)
    (users / "test_example_wrong_focal.py").write_text(example.replace(GOOD_FOCAL, WRONG_FOCAL))
    report = users / "report.xml"
    site = entry_point_metadata(tmp_path / "site")
    done = run_pytest(users, user_environment(site), "-n", "2", f"--junitxml={report}", "-rA")
    output = done.stdout + done.stderr
    assert done.returncode == 1, output[-6000:]            # one passed, one failed

    cases = {case.get("classname"): case for case in ElementTree.parse(report).iter("testcase")}
    assert set(cases) == {"test_example", "test_example_wrong_focal"}, output[-3000:]
    good, wrong = cases["test_example"], cases["test_example_wrong_focal"]
    assert good.find("failure") is None and good.find("error") is None, output[-6000:]
    failure = wrong.find("failure")
    assert failure is not None, output[-6000:]
    # Readable: the check that failed, by how much, and what usually causes it.
    message = failure.get("message", "")
    print(f"the wrong focal length's failure:\n{message}")
    assert "pelvis depth error" in message and "too far" in message, message
    assert "focal_length_px" in message and "PA-MPJPE" not in message.split("measured:")[0], message

    def properties(case) -> dict[str, str]:
        return {p.get("name"): p.get("value") for p in case.iter("property")}

    good_props, wrong_props = properties(good), properties(wrong)
    # Two domains, and the two nodes really ran at the same time: the frame counts that
    # assert_frames checked (exactly the 300 frames played, no more, reached each node and came
    # out) would have doubled had either heard the other's player or node.
    assert good_props["ros_domain_id"] != wrong_props["ros_domain_id"]
    good_start, good_stop = map(float, good_props["mfpm_node_running"].split())
    wrong_start, wrong_stop = map(float, wrong_props["mfpm_node_running"].split())
    assert max(good_start, wrong_start) < min(good_stop, wrong_stop), (good_props, wrong_props)
    assert "frames in vs out" not in output


def test_without_rclpy_the_plugin_costs_nothing_and_a_fixture_says_what_to_install(tmp_path):
    from mfpm_ros.testing.ros import RCLPY_MISSING

    users = tmp_path / "users_repo"
    users.mkdir()
    # A plugin loaded before the entry points: rclpy cannot be imported in this pytest.
    (users / "no_rclpy.py").write_text("import sys\nsys.modules['rclpy'] = None\n")
    (users / "test_user.py").write_text(
        "def test_without_ros():\n    assert True\n\n\n"
        "def test_with_the_node(mfpm_node):\n    mfpm_node()\n")
    site = entry_point_metadata(tmp_path / "site")
    done = run_pytest(users, user_environment(site, users), "-p", "no_rclpy", "-rA")
    output = done.stdout + done.stderr
    assert done.returncode == 1, output
    assert "1 passed, 1 error" in output, output
    assert output.count(RCLPY_MISSING) == 1, output       # one message, once
    assert "Traceback" not in output, output

    # Importing the plugin and the API loads neither ROS nor the heavy libraries.
    probe = ("import sys, mfpm_ros.testing, mfpm_ros.testing.plugin; "
             "print(sorted(m for m in ('rclpy', 'torch', 'numpy', 'mfpm_ros.ros.node') if m in sys.modules))")
    loaded = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                            env=user_environment(site), timeout=120, check=True)
    assert loaded.stdout.strip() == "[]", loaded.stdout + loaded.stderr


@pytest.mark.timeout(600)
def test_fixtures_play_record_and_stamps_on_a_stamped_bag(mfpm_node, record, play_bag, tmp_path):
    """The project's own use of the plugin fixtures: a pose_array bag (stamped) through the
    node; the outputs carry the input stamps, in order, and are as accurate as the replay."""
    from mfpm_ros.bags.make_bag import make_bag
    from mfpm_ros.testing import (assert_accuracy, assert_frames, assert_stamps_preserved,
                                  latency_ms)

    bag = tmp_path / "walk_pose_array.mcap"
    make_bag(str(bag), sequence="Walking", people=2, seconds=2.0, input_type="pose_array")
    node = mfpm_node(input_type="pose_array", drop_policy="none", focal_length_px=900.0)
    outputs = record(["/mfpm/joints", "/mfpm/smpl"])
    played = play_bag(bag, topics=["/keypoints", "/camera_info"], rate=2.0)
    counts = assert_frames(node, played, outputs)
    assert counts["frames_in"] == played.count("/keypoints") == 60 and counts["dropped"] == 0
    assert outputs.count("/mfpm/smpl") == 60
    assert_stamps_preserved(bag, outputs)
    score = assert_accuracy(outputs, bag, pa_mpjpe_mm=80.0, depth_error=0.10)
    assert score.frames == 60
    latency = latency_ms(outputs)
    assert set(latency) == {"p50", "p95", "p99", "max"}
