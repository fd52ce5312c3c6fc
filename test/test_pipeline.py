"""The node's pipeline (mfpm_ros.ros.pipeline.Pipeline, what mfpm_node and mfpm_replay run) on
keypoint messages, without DDS: the mesh schedule and marker lifetimes, `max_people` and
`keypoint_layout`. The fits are real (the shipped open model); the keypoints come from the
benchmark's generator without detector noise, with the true camera."""
from __future__ import annotations

import numpy as np
import pytest

from mfpm_ros.bench.metrics import pa_mpjpe
from mfpm_ros.ros.pipeline import Pipeline, PipelineSettings
from msg_adapters.inputs import AdapterError
from node_helpers import CAMERA_PARAMETERS, MARKER_ADD, float32_message, joints_array, pose_array_message, sequence

FRAME_NS = 1_000_000_000 // 30         # 30 Hz
LAYOUT_PA_BOUND_MM = {"body25": 70.0, "coco17": 235.0, "coco18": 235.0}
MAX_PEOPLE_PA_BOUND_MM = 120.0


def pipeline(**settings) -> Pipeline:
    return Pipeline(PipelineSettings(**{**CAMERA_PARAMETERS, **settings}))


def markers(output):
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import MarkerArray

    return deserialize_message(output.markers, MarkerArray).markers


def lifetime_s(marker) -> float:
    return marker.lifetime.sec + marker.lifetime.nanosec * 1e-9


def has_mesh(output) -> bool:
    return any(m.ns == "mesh" for m in markers(output))


@pytest.fixture(scope="module")
def mesh_pipeline():
    return pipeline(input_type="pose_array", mesh_rate_hz=10.0, marker_lifetime_s=0.1)


def run(pipe: Pipeline, stamps: list[int]) -> list:
    """One person's frames (the Chatting sequence, cycled) at the given stamps."""
    seq = sequence()
    return [pipe.process(pose_array_message(seq.frames[i % len(seq.frames)].keypoints, stamp, "cam"), 0)
            for i, stamp in enumerate(stamps)]


def test_mesh_follows_a_fixed_schedule_in_stamp_time(mesh_pipeline):
    # 30 Hz in, 10 Hz mesh: exactly every third frame for the whole second. A camera's 30 Hz
    # stamps are 33,333,333 ns apart, so every third frame comes 1 ns before 1/10 s has passed:
    # a schedule without tolerance would skip it and give 7.5 Hz. Then 25 Hz in: 10 meshes a
    # second still.
    start = 5_000_000_000
    outputs = run(mesh_pipeline, [start + i * FRAME_NS for i in range(30)])
    assert [i for i, out in enumerate(outputs) if has_mesh(out)] == list(range(0, 30, 3))
    start_25 = start + 2_000_000_000
    outputs = run(mesh_pipeline, [start_25 + i * 40_000_000 for i in range(25)])
    assert sum(has_mesh(out) for out in outputs) == 10
    assert has_mesh(outputs[0])                      # the first frame after a pause has one


def test_mesh_after_a_stamp_goes_backwards_and_lifetimes(mesh_pipeline):
    start = 20_000_000_000
    first = run(mesh_pipeline, [start, start + FRAME_NS])
    assert [has_mesh(out) for out in first] == [True, False]
    # A bag loop: the stamp goes back; the mesh clock restarts at once.
    [again] = run(mesh_pipeline, [start - 10 * FRAME_NS])
    assert has_mesh(again)
    # Joints and skeleton live marker_lifetime_s; the mesh two mesh periods (it is replaced
    # only every period, and must not flicker off in between). The restarted track's old markers
    # go out as DELETEs (lifetime 0) in the same array; only what is drawn has a lifetime.
    for marker in (m for m in markers(again) if m.action == MARKER_ADD):
        expected = 0.2 if marker.ns == "mesh" else 0.1
        assert lifetime_s(marker) == pytest.approx(expected), marker.ns


def test_no_mesh_when_off_or_at_rate_zero():
    seq = sequence()
    for settings in ({"publish_mesh": False}, {"mesh_rate_hz": 0.0}):
        pipe = pipeline(input_type="pose_array", **settings)
        outputs = [pipe.process(pose_array_message(seq.frames[i].keypoints, 1_000 + i * FRAME_NS, "cam"), 0)
                   for i in range(4)]
        assert not any(has_mesh(out) for out in outputs), settings
        assert all({"joints", "skeleton"} <= {m.ns for m in markers(out)} for out in outputs)


def test_mesh_resolution_display_and_full_draw_the_same_body():
    # The default display mesh is the open model's 8000-face decimation: its triangles are made
    # of the full mesh's own vertices, posed exactly as in the full mesh of the same fit.
    seq = sequence()
    message = pose_array_message(seq.frames[0].keypoints, 1_000, "cam")
    meshes = {}
    for resolution in ("display", "full"):
        pipe = pipeline(input_type="pose_array", mesh_resolution=resolution)
        [mesh] = [m for m in markers(pipe.process(message, 0)) if m.ns == "mesh"]
        meshes[resolution] = np.array([[p.x, p.y, p.z] for p in mesh.points])
        vertex_ids, faces = pipe.model.mesh(resolution)
        assert len(mesh.points) == 3 * len(faces)
    display_ids, _ = pipe.model.mesh("display")
    assert len(meshes["display"]) == 3 * 8000 and len(meshes["full"]) == 3 * 24724
    full_vertices = {tuple(v) for v in meshes["full"]}
    display_vertices = {tuple(v) for v in meshes["display"]}
    assert len(display_vertices) == len(display_ids)
    assert display_vertices <= full_vertices
    with pytest.raises(ValueError, match="mesh_resolution 'coarse'"):
        pipeline(mesh_resolution="coarse")


def test_max_people_keeps_the_most_confident():
    seq = sequence(people=3, view_deg=0.0)
    frame = seq.frames[0]
    keypoints = frame.keypoints.copy()
    assert keypoints.shape[0] == 3
    keypoints[1, :, 2] *= 0.4                       # the middle person is the least sure
    pipe = pipeline(input_type="pose_array", max_people=2, publish_mesh=False)
    out = pipe.process(pose_array_message(keypoints, 1_000, "cam"), 0)
    fitted = joints_array(out.joints)
    assert fitted.shape == (2, 25, 3)
    # The two kept are people 0 and 2, in their input order.
    for got, truth in zip(fitted, frame.joints3d[[0, 2]]):
        assert np.linalg.norm(got[8] - truth[8]) < 0.15 * truth[8, 2]
        assert pa_mpjpe(got, truth) < MAX_PEOPLE_PA_BOUND_MM
    assert pipe.stats.people_truncated == 1
    assert pipe.stats.summary()["people_over_max"] == 1
    everyone = pipeline(input_type="pose_array", publish_mesh=False)
    assert joints_array(everyone.process(pose_array_message(keypoints, 1_000, "cam"), 0).joints).shape[0] == 3


@pytest.mark.parametrize("layout", ["body25", "coco17", "coco18"])
def test_keypoint_layout_names_the_order_or_refuses(layout):
    """Each layout's message is fitted the same with `auto` (from the count) and with its own
    name, accurately; named as any other layout it is refused with the reason and counted."""
    seq = sequence(layout=layout)
    msg = float32_message(seq.frames[0].keypoints)
    fits = {}
    for setting in ("auto", layout):
        pipe = pipeline(keypoint_layout=setting, publish_mesh=False)
        fits[setting] = joints_array(pipe.process(msg, 1_000).joints)
    np.testing.assert_allclose(fits["auto"], fits[layout], atol=1e-9)
    assert fits[layout].shape == (1, 25, 3)
    # A cold fit of this frame, measured: 35 mm from BODY_25, 116 / 115 mm from COCO-17 / -18
    # (no feet, no mid-hip: the pose is less determined). Bounds about twice that.
    assert pa_mpjpe(fits[layout][0], seq.frames[0].joints3d[0]) < LAYOUT_PA_BOUND_MM[layout]
    for other in {"body25", "coco17", "coco18"} - {layout}:
        pipe = pipeline(keypoint_layout=other, publish_mesh=False)
        with pytest.raises(AdapterError) as refused:
            pipe.process(msg, 1_000)
        assert other in str(refused.value), str(refused.value)
        assert pipe.stats.rejected == 1 and pipe.stats.frames_fitted == 0
