"""The package builds and installs like a ROS 2 package, and the real ROS 2 runtime works."""
from __future__ import annotations

import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PYTHON = sys.executable

# Executables a `ros2 run mfpm_ros <exe>` must find in the install space.
EXECUTABLES = ("mfpm_node", "mfpm_fit")


def imported_ros_packages() -> set[str]:
    """Top-level ROS packages that the project's code imports."""
    ros_packages = {"rclpy", "std_msgs", "geometry_msgs", "sensor_msgs", "visualization_msgs",
                    "diagnostic_msgs", "builtin_interfaces", "rosidl_runtime_py", "tf2_ros",
                    "rcl_interfaces", "rosgraph_msgs", "launch", "launch_ros", "ament_index_python"}
    found = set()
    sources = [REPO / "mfpm_ros", REPO / "msg_adapters", REPO / "launch"]
    for path in (p for source in sources for p in source.rglob("*.py")):
        for match in re.finditer(r"^\s*(?:from|import)\s+([a-zA-Z_]\w*)", path.read_text(), re.M):
            if match.group(1) in ros_packages:
                found.add(match.group(1))
    return found


def test_package_xml_parses_and_matches_setup():
    from catkin_pkg.package import parse_package

    package = parse_package(str(REPO / "package.xml"))
    assert package.name == "mfpm_ros"
    assert package.package_format == 3
    assert [lic for lic in package.licenses] == ["Apache-2.0"]
    assert package.get_build_type() == "ament_python"
    exec_depends = {dep.name for dep in package.exec_depends}
    assert {"rclpy", "std_msgs", "geometry_msgs", "sensor_msgs", "visualization_msgs",
            "diagnostic_msgs"} <= exec_depends
    missing = imported_ros_packages() - exec_depends
    assert not missing, f"package.xml lacks exec_depend for imported ROS packages: {missing}"
    assert "python3-pytest" in {dep.name for dep in package.test_depends}
    setup_version = subprocess.run([PYTHON, "setup.py", "--version"], cwd=REPO, check=True,
                                   capture_output=True, text=True).stdout.split()[-1]
    assert setup_version == package.version


def test_colcon_build_install_space(tmp_path):
    colcon = Path(PYTHON).with_name("colcon")
    result = subprocess.run(
        [str(colcon), "--log-base", str(tmp_path / "log"), "build", "--base-paths", str(REPO),
         "--build-base", str(tmp_path / "build"), "--install-base", str(tmp_path / "install"),
         "--packages-select", "mfpm_ros", "--event-handlers", "console_direct+"],
        cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-4000:]
    install = tmp_path / "install" / "mfpm_ros"
    assert (install / "share/ament_index/resource_index/packages/mfpm_ros").is_file()
    assert (install / "share/mfpm_ros/package.xml").is_file()
    for executable in EXECUTABLES:
        assert (install / "lib/mfpm_ros" / executable).is_file(), executable
    assert list(install.rglob("open_body_neutral.npz")), "the open body model is not installed"


PUBLISHER = textwrap.dedent("""
    import sys, rclpy
    from std_msgs.msg import Float32MultiArray
    rclpy.init()
    node = rclpy.create_node("foundation_publisher")
    publisher = node.create_publisher(Float32MultiArray, "foundation_check", 10)
    count = 0
    def tick():
        global count
        count += 1
        publisher.publish(Float32MultiArray(data=[float(count), 2.5, -1.0]))
    node.create_timer(0.05, tick)
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
""")


def test_two_processes_exchange_over_dds(ros_endpoint, ros_process):
    from std_msgs.msg import Float32MultiArray

    from mfpm_ros.testing import wait_until

    received = ros_endpoint.collect("foundation_check", Float32MultiArray)
    publisher = ros_process([PYTHON, "-c", PUBLISHER])
    ros_endpoint.wait_for_publishers("foundation_check", timeout_s=30)
    wait_until(lambda: len(received) >= 3 or not publisher.running(), 30, "3 messages")
    publisher.check()
    assert [list(m.data)[1:] for m in received[:3]] == [[2.5, -1.0]] * 3
    counters = [m.data[0] for m in received]
    assert counters == sorted(counters)
