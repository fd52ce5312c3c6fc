"""mfpm_node over real DDS: the node runs as a separate process on the test's private domain and
this process talks to it through topics and parameter services, as a detector and RViz would.

Four node processes serve the whole module (the model loads once per process):
- `/mfpm`        float32_multiarray input, drop_policy none, started with the shipped
                 config/mfpm.yaml (root namespace: the YAML's `mfpm:` key matches /mfpm only);
- `/pose/mfpm`   pose_array input (stamped), drop_policy none;
- `/latest/mfpm` pose_array input, drop_policy latest;
- `/sensor/mfpm` pose_array input, input_qos best_effort.
The keypoints come from mfpm_ros.bench.synth (the benchmark's generator) without detector noise and
with the true camera, so the 3D joints can be compared with the truth that generated them.
"""
from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from mfpm_ros.bench.metrics import pa_mpjpe

from mfpm_ros.ros.processes import node_command
from mfpm_ros.testing import RosProcess, wait_until
from node_helpers import (CAMERA_PARAMETERS, NodeHandle, all_finite, float32_message,
                          joints_array, malformed_float32_messages, MARKER_ADD, marker_ids,
                          marker_namespaces, nan_float32_message, pose_array_message, sequence,
                          stamp_ns, started_nodes)

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.timeout(900)

# Exact keypoints and the true camera. From one view the body's size and its distance trade
# off (a slightly smaller body slightly nearer projects the same), so the pose is compared after
# similarity alignment (PA-MPJPE, what the paper reports) and the absolute position by the
# pelvis depth, which the alignment does not see (a wrong focal length or frame moves it by tens
# of percent). Bounds about twice the value measured through the same pipeline (the fitter of
# 2026-12-16): Chatting seen from 20 degrees 35-38.5 mm and the pelvis 6.8-6.9 % short; two
# people 27-35 mm.
PA_MPJPE_TOLERANCE_MM = 75.0
DEPTH_TOLERANCE = 0.14
# make_bag's 0.5 s Chatting with detector-like noise, mean over the frames, measured: yolo
# 38.9 mm, hri_skeleton2d 73.7 mm (COCO-18 without feet, normalised coordinates), openpose_ros
# and openpose_ros2 20.5 mm.
THIRD_PARTY_PA_BOUND_MM = {"yolo": 80.0, "hri_skeleton2d": 150.0, "openpose_ros": 45.0,
                           "openpose_ros2": 45.0}
START_NS = 1_000_000_000_000            # stamps of the synthetic frames (1000 s)


def _sequence_keypoints(seq, index: int) -> np.ndarray:
    return seq.frames[index % len(seq.frames)].keypoints


@pytest.fixture(scope="module")
def ros(ros_endpoint):
    return ros_endpoint


@pytest.fixture(scope="module")
def nodes(ros_endpoint):
    """The three node processes, started together (their model loads overlap)."""
    specs = {
        "float": ("", "float32_multiarray", {"drop_policy": "none", "camera_frame": "cam_float"},
                  ["--params-file", str(REPO / "config/mfpm.yaml")]),
        "pose": ("/pose", "pose_array", {"input_type": "pose_array", "drop_policy": "none"}, []),
        "latest": ("/latest", "pose_array", {"input_type": "pose_array", "drop_policy": "latest"}, []),
        "sensor": ("/sensor", "pose_array", {"input_type": "pose_array", "drop_policy": "none",
                                             "input_qos": "best_effort"}, []),
    }
    with started_nodes(ros_endpoint, specs) as started:
        yield started


def _fit_and_collect(node: NodeHandle, messages, *, gap_s: float = 0.0) -> list[tuple]:
    """Publishes messages, waits for one output per message; (joints, smpl, markers) each."""
    node.clear()
    for msg in messages:
        node.publish(msg)
        if gap_s:
            time.sleep(gap_s)
    node.wait_outputs(len(messages))
    return list(zip(node.joints, node.smpl, node.markers))


# ----------------------------------------------------------------------------------------------
# Configuration files

def test_config_yaml_lists_every_parameter_with_its_default():
    from mfpm_ros.ros.parameters import parameter_specs

    data = yaml.safe_load((REPO / "config/mfpm.yaml").read_text())
    values = data["mfpm"]["ros__parameters"]
    assert list(values) == [spec.name for spec in parameter_specs()]
    for spec in parameter_specs():
        assert values[spec.name] == spec.default and type(values[spec.name]) is type(spec.default), spec.name


def test_launch_file_is_valid_python_with_the_launch_entry_point():
    # `launch` cannot be installed here (no wheels), so it is only parsed, not run.
    import ast

    tree = ast.parse((REPO / "launch/mfpm.launch.py").read_text())
    functions = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in functions
    source = (REPO / "launch/mfpm.launch.py").read_text()
    assert 'executable="mfpm_node"' in source and 'name="mfpm"' in source


def test_fast_dds_profile_only_when_the_user_has_none(monkeypatch):
    import os
    import xml.etree.ElementTree as ElementTree

    from mfpm_ros.ros import fast_dds

    for name in fast_dds.DDS_SETTINGS + ("RMW_IMPLEMENTATION",):
        monkeypatch.delenv(name, raising=False)
    path = fast_dds.configure_fast_dds()
    try:
        assert path and ElementTree.parse(path).getroot().tag.endswith("profiles")
        assert os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] == path
    finally:
        os.unlink(path)
    monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", "/users/own.xml")
    assert fast_dds.configure_fast_dds() is None
    monkeypatch.delenv("FASTRTPS_DEFAULT_PROFILES_FILE")
    monkeypatch.setenv("RMW_IMPLEMENTATION", "rmw_cyclonedds_cpp")
    assert fast_dds.configure_fast_dds() is None


def test_params_file_loads(nodes):
    """The float node was started with --params-file config/mfpm.yaml (plus -p overrides)."""
    from mfpm_ros.ros.parameters import parameter_specs

    node = nodes["float"]
    values = node.get_parameters(*[spec.name for spec in parameter_specs()])
    yaml_values = yaml.safe_load((REPO / "config/mfpm.yaml").read_text())["mfpm"]["ros__parameters"]
    overrides = {**CAMERA_PARAMETERS, "drop_policy": "none", "camera_frame": "cam_float"}
    assert values == {**yaml_values, **overrides}


# ----------------------------------------------------------------------------------------------
# Outputs

def test_float32_input_gives_markers_joints_smpl_and_diagnostics(nodes):
    node = nodes["float"]
    seq = sequence()
    indices = [0, 1, 2, 3]
    before = node.wait_diagnostics()
    sent_after_ns = time.time_ns()
    outputs = _fit_and_collect(node, [float32_message(_sequence_keypoints(seq, i)) for i in indices],
                               gap_s=0.05)
    received_by_ns = time.time_ns()
    for i, (joints, smpl, markers) in zip(indices, outputs):
        # No header on Float32MultiArray: stamped on receipt, framed with camera_frame.
        assert joints.header.frame_id == "cam_float"
        assert sent_after_ns <= stamp_ns(joints.header) <= received_by_ns
        assert all(m.header.frame_id == "cam_float" and m.header.stamp == joints.header.stamp
                   for m in markers.markers)
        predicted = joints_array(joints)
        truth = seq.frames[i].joints3d
        assert predicted.shape == truth.shape == (1, 25, 3)
        assert pa_mpjpe(predicted[0], truth[0]) < PA_MPJPE_TOLERANCE_MM
        assert abs(predicted[0, 8, 2] - truth[0, 8, 2]) < DEPTH_TOLERANCE * truth[0, 8, 2]
        assert len(smpl.data) == 85
        assert [(d.label, d.size) for d in smpl.layout.dim] == [("person", 1), ("param", 85)]
        assert {"joints", "skeleton"} <= marker_namespaces(markers)
        assert all_finite(joints) and all_finite(markers) and all_finite(smpl)
    # The mesh goes out at mesh_rate_hz (10 Hz of stamp time): frames 50 ms apart carry it in
    # at least one of the four; the first frame after a pause always does.
    assert "mesh" in marker_namespaces(outputs[0][2])
    # A report taken after the last of these frames counts exactly these four more fits.
    last_ns = stamp_ns(outputs[-1][0].header)
    values = node.wait_diagnostics(
        lambda v: int(v["frames_fitted"]) >= int(before["frames_fitted"]) + len(indices),
        what="diagnostics counting the fitted frames")
    assert stamp_ns(node.diagnostics[-1].header) > last_ns
    assert int(values["frames_fitted"]) - int(before["frames_fitted"]) == len(indices)
    assert int(values["people_fitted"]) - int(before["people_fitted"]) == len(indices)
    assert values["model"] == "open_body_neutral"
    assert int(values["dropped"]) == int(before["dropped"])


def test_pose_array_outputs_carry_the_input_stamp_and_frame(nodes):
    node = nodes["pose"]
    seq = sequence()
    stamps = [START_NS + 7_000_000 * i + 123 for i in range(3)]
    outputs = _fit_and_collect(node, [pose_array_message(_sequence_keypoints(seq, i), stamp, "cam_pose")
                                      for i, stamp in enumerate(stamps)])
    for i, (stamp, (joints, smpl, markers)) in enumerate(zip(stamps, outputs)):
        assert stamp_ns(joints.header) == stamp and joints.header.frame_id == "cam_pose"
        assert all(stamp_ns(m.header) == stamp and m.header.frame_id == "cam_pose"
                   for m in markers.markers)
        assert {"joints", "skeleton"} <= marker_namespaces(markers)
        assert len(smpl.data) == 85
        assert pa_mpjpe(joints_array(joints)[0], seq.frames[i].joints3d[0]) < PA_MPJPE_TOLERANCE_MM


def test_two_people_keep_two_stable_tracks(nodes):
    node = nodes["pose"]
    seq = sequence(people=2, name="Chatting", view_deg=0.0)
    frames = seq.frames[:8]
    outputs = _fit_and_collect(node, [pose_array_message(f.keypoints, f.stamp_ns + START_NS, "cam")
                                      for f in frames], gap_s=0.03)
    ids = [marker_ids(markers) for _, _, markers in outputs]
    assert len(ids[0]) == 2, ids
    assert all(frame_ids == ids[0] for frame_ids in ids), ids
    for ns in ("skeleton",):
        assert all(marker_ids(markers, ns) == ids[0] for _, _, markers in outputs)
    colours = {(m.color.r, m.color.g, m.color.b) for m in outputs[0][2].markers
               if m.ns == "joints" and m.action == MARKER_ADD}
    assert len(colours) == 2
    for frame, (joints, smpl, _) in zip(frames, outputs):
        assert len(joints.poses) == 50 and len(smpl.data) == 170
        predicted = joints_array(joints)
        # Person order follows the tracks; match each truth to its nearest fitted body.
        for truth in frame.joints3d:
            errors = [pa_mpjpe(p, truth) for p in predicted
                      if np.linalg.norm(p[8] - truth[8]) < DEPTH_TOLERANCE * truth[8, 2] + 0.3]
            assert errors and min(errors) < PA_MPJPE_TOLERANCE_MM


def test_a_frame_with_nobody_deletes_all_markers(nodes):
    node = nodes["float"]
    [(joints, smpl, markers)] = _fit_and_collect(node, [float32_message(np.zeros((0, 25, 3)))])
    assert [(m.action, m.ns) for m in markers.markers] == [(3, "")]   # Marker.DELETEALL
    assert len(joints.poses) == 0 and len(smpl.data) == 0


# ----------------------------------------------------------------------------------------------
# Drop policies

def test_drop_policy_none_fits_all_100_frames_sent_at_100_hz(nodes):
    node = nodes["pose"]
    seq = sequence()
    before = node.wait_diagnostics(lambda v: True)
    stamps = [START_NS + 10_000_000_000 + 10_000_000 * i for i in range(100)]
    node.clear()
    for i, stamp in enumerate(stamps):
        node.publish(pose_array_message(_sequence_keypoints(seq, i), stamp, "cam"))
        time.sleep(0.01)
    node.wait_outputs(100, timeout_s=120)
    assert [stamp_ns(j.header) for j in node.joints] == stamps      # every frame, in order
    assert all(len(j.poses) == 25 for j in node.joints)
    after = node.wait_diagnostics(lambda v: int(v["frames_in"]) >= int(before["frames_in"]) + 100)
    assert int(after["dropped"]) == int(before["dropped"])


def test_drop_policy_latest_stays_current_and_counts_drops(nodes):
    node = nodes["latest"]
    seq = sequence()
    before = node.wait_diagnostics(lambda v: True)
    stamps = [START_NS + 20_000_000_000 + 10_000_000 * i for i in range(100)]
    messages = [pose_array_message(_sequence_keypoints(seq, i), s, "cam") for i, s in enumerate(stamps)]
    node.clear()
    # The same 100 frames as above, as one burst: far faster than anything can be fitted.
    for msg in messages:
        node.publish(msg)
    wait_until(lambda: node.joints and stamp_ns(node.joints[-1].header) == stamps[-1], 60,
               "the newest frame's output")
    received = [stamp_ns(j.header) for j in node.joints]
    assert received == sorted(received) and set(received) <= set(stamps)
    assert len(received) < len(stamps)
    expected_in = int(before["frames_in"]) + len(received)
    after = node.wait_diagnostics(
        lambda v: int(v["frames_in"]) == expected_in
        and int(v["dropped"]) - int(before["dropped"]) == len(stamps) - len(received),
        what=f"diagnostics with {len(stamps) - len(received)} drops")
    assert int(after["dropped"]) > int(before["dropped"])


# ----------------------------------------------------------------------------------------------
# Input QoS

def test_best_effort_input_hears_a_sensor_data_publisher(nodes, ros):
    """input_qos best_effort: the subscription is best effort in the DDS graph, a publisher with
    sensor-data QoS (best effort, as camera drivers and detectors use) reaches it and every frame
    is fitted; the default reliable subscription refuses that publisher as incompatible."""
    from geometry_msgs.msg import PoseArray
    from rclpy.event_handler import PublisherEventCallbacks
    from rclpy.qos import ReliabilityPolicy, qos_profile_sensor_data

    node, reliable = nodes["sensor"], nodes["pose"]

    def reliability(handle) -> list:
        return [info.qos_profile.reliability
                for info in ros.node.get_subscriptions_info_by_topic(handle.input_topic)
                if info.node_name == "mfpm"]
    assert reliability(node) == [ReliabilityPolicy.BEST_EFFORT]
    assert reliability(reliable) == [ReliabilityPolicy.RELIABLE]

    publisher = ros.node.create_publisher(PoseArray, node.input_topic, qos_profile_sensor_data)
    incompatible: list = []
    refused = ros.node.create_publisher(
        PoseArray, reliable.input_topic, qos_profile_sensor_data,
        event_callbacks=PublisherEventCallbacks(incompatible_qos=incompatible.append))
    try:
        ros.wait_for_subscribers(publisher)
        seq = sequence()
        stamps = [START_NS + 30_000_000_000 + 33_333_333 * i for i in range(5)]
        node.clear()
        for i, stamp in enumerate(stamps):
            msg = pose_array_message(_sequence_keypoints(seq, i), stamp, "cam")

            def answered() -> bool:
                # Best effort may lose a sample: send again until this stamp comes back.
                if not any(stamp_ns(j.header) == stamp for j in node.joints):
                    publisher.publish(msg)
                    return False
                return True
            wait_until(answered, 60, f"the output of frame {i}", poll_s=0.5)
        assert sorted({stamp_ns(j.header) for j in node.joints}) == stamps
        assert all(len(j.poses) == 25 and all_finite(j) for j in node.joints)
        # Discovery found the reliable node's subscription and refused the match.
        wait_until(lambda: incompatible, 60, "the incompatible-QoS event")
        assert refused.get_subscription_count() == 0
    finally:
        ros.node.destroy_publisher(publisher)
        ros.node.destroy_publisher(refused)


# ----------------------------------------------------------------------------------------------
# Malformed input

def test_malformed_messages_are_counted_warned_and_the_next_good_one_fitted(nodes):
    node = nodes["float"]
    seq = sequence()
    malformed = malformed_float32_messages()
    before = node.wait_diagnostics(lambda v: True)
    log_before = node.process.output()
    started = time.monotonic()
    for k, (what, bad) in enumerate(malformed.items()):
        node.clear()
        node.publish(bad)
        node.publish(float32_message(_sequence_keypoints(seq, k)))
        node.wait_outputs(1)
        assert len(node.joints) == 1, what                    # the bad one produced nothing
        assert len(node.joints[0].poses) == 25, what          # the good one was fitted
    # NaN everywhere: readable, sanitised to "no keypoints", so nobody is fitted (and nothing
    # non-finite goes out); the next good frame is fitted.
    node.clear()
    node.publish(nan_float32_message())
    node.publish(float32_message(_sequence_keypoints(seq, 0)))
    node.wait_outputs(2)
    assert [len(j.poses) for j in node.joints] == [0, 25]
    assert all(all_finite(m) for m in list(node.joints) + list(node.markers) + list(node.smpl))
    elapsed_s = time.monotonic() - started

    after = node.wait_diagnostics(
        lambda v: int(v["rejected"]) - int(before["rejected"]) == len(malformed),
        what=f"{len(malformed)} more rejects in diagnostics")
    assert after["last_rejection"]
    wait_until(lambda: "malformed keypoint message rejected" in node.process.output()[len(log_before):],
               10, "the warning")
    warnings = node.process.output()[len(log_before):].count("malformed keypoint message rejected")
    # Rate-limited: one warning per WARN_EVERY_S (2 s) at most, not one per message.
    assert 1 <= warnings <= 2 + elapsed_s / 2.0
    node.process.check()


# ----------------------------------------------------------------------------------------------
# Parameters

def test_set_parameters_refuses_bad_values_with_a_reason(nodes):
    import torch

    node = nodes["float"]
    refused = {
        "drop_policy": ("sometimes", "drop_policy"),
        "init": ("sideways", "init"),
        "keypoint_layout": ("body99", "keypoint_layout"),
        "focal_length_px": (-5.0, "out of range"),
        "mesh_rate_hz": (-1.0, "out of range"),
        "max_people": (0, "out of range"),
        "model_path": ("/nonexistent/model.npz", "not an existing file"),
        "gmm_path": ("/nonexistent/gmm_08.pkl", "not an existing file"),
        "input_type": ("pose_array", "read-only"),
        "input_qos": ("best_effort", "read-only"),
        "device": ("tpu", "device"),
        "camera_frame": (3, "type"),
    }
    if not torch.cuda.is_available():
        refused["device"] = ("cuda", "not available")
    before = node.get_parameters(*refused)
    for name, (value, reason) in refused.items():
        [result] = node.set_parameters(**{name: value})
        assert not result.successful, name
        assert reason.lower() in result.reason.lower(), (name, result.reason)
    assert node.get_parameters(*refused) == before
    # Good values are taken; an integer for a float parameter is accepted as a float.
    [result] = node.set_parameters(mesh_rate_hz=5)
    assert result.successful, result.reason
    assert node.get_parameters("mesh_rate_hz") == {"mesh_rate_hz": 5.0}
    [result] = node.set_parameters(mesh_rate_hz=10.0)
    assert result.successful


def _start_and_wait_exit(ros_domain, commands: dict[str, list[str]], timeout_s: float = 240.0):
    processes = {key: RosProcess(command, ros_domain) for key, command in commands.items()}
    try:
        wait_until(lambda: not any(p.running() for p in processes.values()), timeout_s,
                   "the refused nodes to exit")
        return {key: (p.process.returncode, p.output()) for key, p in processes.items()}
    finally:
        for p in processes.values():
            p.stop()


def test_bad_parameter_values_at_start_are_refused_with_a_reason(ros_domain, tmp_path):
    import torch

    corrupt = tmp_path / "corrupt_model.npz"
    corrupt.write_bytes(b"PK\x03\x04 this is not a zip archive")
    cases = {
        "drop_policy": ({"drop_policy": "sometimes"}, 2, "drop_policy 'sometimes' is not one of"),
        "init": ({"init": "sideways"}, 2, "init 'sideways' is not one of"),
        "range": ({"focal_length_px": -5.0}, 2, "out of range"),
        "missing model": ({"model_path": "/nonexistent/model.npz"}, 2, "not an existing file"),
        "third-party type": ({"input_type": "yolo"}, 2, "yolo_msgs"),
        "unknown type": ({"input_type": "csv"}, 2, "input_type 'csv' is not one of"),
        "corrupt model": ({"model_path": str(corrupt)}, 1, str(corrupt)),
    }
    cases["mesh alpha"] = ({"mesh_alpha": 0.0}, 2, "out of range")
    if not torch.cuda.is_available():
        cases["cuda"] = ({"device": "cuda"}, 2, "not available")
    from mfpm_ros.ros.parameters import tf2_msgs_problem

    if tf2_msgs_problem():       # the PyPI wheels: no tf2_msgs, the static TF cannot be sent
        cases["camera tf"] = ({"publish_camera_tf": True}, 2, "needs the tf2_msgs message package")
    results = _start_and_wait_exit(ros_domain, {
        key: node_command(parameters, namespace=f"/refused{i}") for i, (key, (parameters, _, _)) in enumerate(cases.items())})
    for key, (_, code, reason) in cases.items():
        returncode, output = results[key]
        assert returncode == code, (key, output)
        assert reason in output, (key, output)
        assert "Traceback" not in output, (key, output)
        errors = [line for line in output.splitlines() if "[ERROR]" in line]
        assert len(errors) == 1, (key, output)        # one clear line


# ----------------------------------------------------------------------------------------------
# Third-party detector messages. Their packages (yolo_msgs, hri_msgs, openpose_ros_msgs,
# openpose_ros2_msgs) cannot be installed here as rclpy messages, so the node cannot subscribe
# to them in this environment (test above: a clear refusal). They are tested through the replay
# tool instead, which runs the node's Pipeline on decoded MCAP messages built from the upstream
# .msg definitions.

@pytest.mark.parametrize("input_type", ["yolo", "hri_skeleton2d", "openpose_ros", "openpose_ros2"])
def test_third_party_types_through_the_replay_pipeline(input_type, tmp_path):
    from mfpm_ros.bags.mcap_io import iter_messages
    from mfpm_ros.bags.make_bag import make_bag
    from mfpm_ros.bags.replay import replay

    bag, out = tmp_path / "in.mcap", tmp_path / "out.mcap"
    make_bag(str(bag), sequence="Chatting", people=1, seconds=0.5, input_type=input_type,
             seed=1, view_deg=10.0)
    summary = replay(str(bag), str(out), mesh=False)
    assert summary.frames == summary.fitted_frames > 0 and summary.rejected == 0
    truth = {stamp_ns(m.msg.header): joints_array(m.msg)
             for m in iter_messages(bag, ["/ground_truth/joints"])}
    fitted = [m.msg for m in iter_messages(out, ["/mfpm/joints"])]
    assert len(fitted) == summary.frames
    errors = []
    for joints in fitted:
        predicted = joints_array(joints)
        assert predicted.shape == (1, 25, 3)
        errors.append(pa_mpjpe(predicted[0], truth[stamp_ns(joints.header)][0]))
    assert np.mean(errors) < THIRD_PARTY_PA_BOUND_MM[input_type], errors


# ----------------------------------------------------------------------------------------------
# CameraInfo and shutdown (last: they change or end the module's nodes)

def test_camera_info_sets_the_intrinsics(nodes, ros):
    """Twice the focal length with the same pixels means a body twice as far away."""
    from sensor_msgs.msg import CameraInfo

    node = nodes["latest"]
    seq = sequence()
    keypoints = _sequence_keypoints(seq, 0)
    [(near, _, _)] = _fit_and_collect(node, [pose_array_message(keypoints, START_NS + 1, "cam")])
    info = CameraInfo(width=1280, height=720, k=[1800.0, 0, 640.0, 0, 1800.0, 360.0, 0, 0, 1.0])
    camera_pub = ros.publisher("/latest/camera_info", CameraInfo, qos=10)
    ros.wait_for_subscribers(camera_pub)
    # Best-effort subscription: repeat until a frame shows the new intrinsics.
    def far_fit():
        camera_pub.publish(info)
        node.clear()
        node.publish(pose_array_message(keypoints, START_NS + 2, "cam"))
        wait_until(lambda: node.joints, 30, "a fit")
        depth = joints_array(node.joints[-1])[0, 8, 2]
        return depth if depth > 1.5 * joints_array(near)[0, 8, 2] else None
    depth = wait_until(far_fit, 60, "a fit with the CameraInfo's focal length", poll_s=0.2)
    assert depth == pytest.approx(2 * joints_array(near)[0, 8, 2], rel=0.15)


def test_clean_shutdown_on_sigint_and_sigterm(nodes):
    for key, sig in (("float", signal.SIGINT), ("pose", signal.SIGTERM)):
        process = nodes[key].process
        process.process.send_signal(sig)
        code = process.process.wait(30)
        output = process.output()
        assert code == 0, output[-3000:]
        assert "Traceback" not in output
        assert "shutting down" in output
