"""ament_python package definition; also installs into a plain virtual environment.

The version comes from package.xml and the dependency pins from requirements.txt, so neither
exists in two copies.
"""
import re
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

HERE = Path(__file__).resolve().parent
PACKAGE = "mfpm_ros"


def package_version() -> str:
    match = re.search(r"<version>([^<]+)</version>", (HERE / "package.xml").read_text())
    return match.group(1).strip()


def runtime_requirements() -> list[str]:
    """The `runtime` block of requirements.txt (the ROS block is the ROS install's business:
    apt on a ROS machine, the PyPI wheels in `make venv`)."""
    block, requirements = None, []
    for line in (HERE / "requirements.txt").read_text().splitlines():
        header = re.match(r"#\s*---\s*(\w+)", line)
        if header:
            block = header.group(1)
        elif block == "runtime" and line.strip() and not line.startswith("#"):
            requirements.append(line.strip())
    return requirements


def pinned(name: str) -> str:
    """The pin of `name` in requirements.txt (extras use the versions the tests ran)."""
    for line in (HERE / "requirements.txt").read_text().splitlines():
        if re.match(rf"{re.escape(name)}\s*==", line.strip()):
            return line.strip()
    raise ValueError(f"{name} is not pinned in requirements.txt")


setup(
    name=PACKAGE,
    version=package_version(),
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*", "msg_adapters", "msg_adapters.*"]),
    package_data={
        PACKAGE: ["data/*.npz", "data/NOTICE"],
        "msg_adapters": ["third_party_msgs/*/*.msg", "third_party_msgs/README.md"],
    },
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/bags", glob("bags/*.mcap") + glob("bags/README.md")),
    ],
    install_requires=runtime_requirements(),
    extras_require={"open-model-build": [pinned("anny"), pinned("warp-lang"),
                                         pinned("fast-simplification")],
                    "ray": [pinned("ray")]},
    python_requires=">=3.10",
    zip_safe=False,
    maintainer="mfpm_ros developers",
    maintainer_email="mfpm-ros@users.noreply.github.com",
    description="3D human pose and body mesh from 2D keypoints (MFPM) for ROS 2",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "mfpm_node = mfpm_ros.ros.node:main",
            "mfpm_fit = mfpm_ros.tools.fit:main",
            "mfpm_bench = mfpm_ros.bench.cli:main",
            "mfpm_make_bag = mfpm_ros.bags.make_bag:main",
            "mfpm_replay = mfpm_ros.bags.replay:main",
            "mfpm_play = mfpm_ros.bags.play_record:play_main",
            "mfpm_record = mfpm_ros.bags.play_record:record_main",
            "mfpm_soak = mfpm_ros.bags.soak:main",
            "mfpm_demo = mfpm_ros.tools.demo:main",
            "mfpm_node_bench = mfpm_ros.bench.node_bench:main",
        ],
        # mfpm_ros.testing's fixtures for any pytest where mfpm_ros is installed; named like
        # the module, so a conftest's `pytest_plugins` naming it too loads it only once.
        "pytest11": ["mfpm_ros.testing.plugin = mfpm_ros.testing.plugin"],
    },
)
