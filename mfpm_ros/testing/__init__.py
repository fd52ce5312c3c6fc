"""mfpm_ros.testing: topic-level tests of mfpm_node for your own CI, with real rclpy and DDS.

The pytest plugin (``mfpm_ros.testing.plugin``, found through the ``pytest11`` entry point once
mfpm_ros is installed) gives the fixtures ``ros_domain``, ``ros_endpoint``, ``ros_process``,
``mfpm_node``, ``play_bag`` and ``record``; this module the checks on what came out::

    from mfpm_ros.testing import assert_accuracy, assert_frames, find_bag, latency_ms

    BAG = find_bag("demo.mcap")      # or the path of one of your own recordings

    def test_people_in_3d(mfpm_node, record, play_bag):
        node = mfpm_node(drop_policy="none", focal_length_px=900.0)
        outputs = record(["/mfpm/joints"])
        played = play_bag(BAG, topics=["/keypoints"])
        assert_frames(node, played, outputs)          # one /mfpm/joints per /keypoints
        assert_accuracy(outputs, BAG, pa_mpjpe_mm=80.0, depth_error=0.07)
        print(latency_ms(outputs))

Importing this module loads neither rclpy nor torch; the names below are loaded on first use.
Without rclpy the fixtures fail with one message saying what to install.
"""
from __future__ import annotations

import importlib

_EXPORTS = {
    # checks (checks.py)
    "assert_frames": "checks", "assert_accuracy": "checks", "assert_stamps_preserved": "checks",
    "accuracy": "checks", "latency_ms": "checks",
    # bags in and out (bags.py)
    "play": "bags", "Played": "bags", "Recording": "bags",
    # the node under test (node.py)
    "NodeHandle": "node", "started_nodes": "node", "stamp_ns": "node",
    # ROS plumbing (ros.py)
    "RosEndpoint": "ros", "RosProcess": "ros", "wait_until": "ros", "require_rclpy": "ros",
    "RclpyMissing": "ros",
}
_FROM_PROCESSES = ("find_bag", "DomainLease")

__all__ = sorted([*_EXPORTS, *_FROM_PROCESSES])


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    if name in _FROM_PROCESSES:
        return getattr(importlib.import_module("mfpm_ros.ros.processes"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
