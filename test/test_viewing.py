"""What a user sees in Foxglove or RViz, checked on real files read back with `rosbags` (its own
MCAP reader, CDR decoder and encoder, none of this project's code):

- every bag the project writes (the committed bags, mfpm_make_bag's and mfpm_replay's output)
  has /tf_static whose chain from `world` to the frame of its people resolves, and through it
  every person's head is above their feet along world's z (people upright, on the grid);
- a person who leaves (bags/leave.mcap) gets an explicit DELETE of every marker the frame they
  are gone, and no marker of anyone lingers;
- the mesh only goes out in the MarkerArray of a frame's joints, opaque;
- two replays of one bag are byte-identical, and every message in every file has zero padding
  (re-encoding the decoded message with rosbags, which zero-fills, gives the stored bytes).
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bag_helpers import read_rosbags

REPO = Path(__file__).resolve().parents[1]
BAGS = REPO / "bags"
COMMITTED = ("demo.mcap", "leave.mcap", "yolo.mcap", "hri_skeleton2d.mcap", "openpose_ros.mcap",
             "openpose_ros2.mcap")
NOSE, NECK, MID_HIP = 0, 1, 8
FEET = [11, 14, 19, 20, 21, 22, 23, 24]        # BODY_25 ankles, toes, heels
MARKER_ADD, MARKER_DELETE, MARKER_DELETEALL = 0, 2, 3


def world_from(transforms, frame: str) -> np.ndarray:
    """4x4 world <- frame, composed here from the decoded TransformStamped list (scipy)."""
    parent = {t.child_frame_id: t for t in transforms}
    matrix, current, hops = np.eye(4), frame, 0
    while current != "world":
        assert current in parent, f"no transform from {current} towards world " \
                                  f"(frames: {sorted(parent)})"
        link = parent[current]
        step = np.eye(4)
        q = link.transform.rotation
        step[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        tr = link.transform.translation
        step[:3, 3] = (tr.x, tr.y, tr.z)
        matrix = step @ matrix
        current = link.header.frame_id
        hops += 1
        assert hops < 10
    return matrix


def people_in_world(messages, transforms, topic: str):
    """[(frame index, person joints (25, 3) in world)] from a BODY_25 PoseArray topic."""
    people = []
    for index, (_, msg, _) in enumerate(messages[topic]):
        joints = np.array([[p.position.x, p.position.y, p.position.z] for p in msg.poses])
        if not len(joints):
            continue
        matrix = world_from(transforms, msg.header.frame_id)
        joints = joints @ matrix[:3, :3].T + matrix[:3, 3]
        people.extend((index, person) for person in joints.reshape(-1, 25, 3))
    return people


def assert_upright(messages, topic: str, *, on_ground: bool) -> None:
    assert "/tf_static" in messages, "no /tf_static"
    transforms = [t for _, msg, _ in messages["/tf_static"] for t in msg.transforms]
    people = people_in_world(messages, transforms, topic)
    assert people, f"no people on {topic}"
    for index, joints in people:
        head, feet = joints[NOSE, 2], joints[FEET, 2]
        # Above every foot point (a running stride lifts one by 0.4 m), well above the lowest.
        assert head > feet.max() + 0.3 and head > feet.min() + 1.0, \
            f"{topic} frame {index}: head z {head:.2f}, feet z {feet.min():.2f}..{feet.max():.2f}"
        assert joints[NECK, 2] > joints[MID_HIP, 2]
        if on_ground:   # ground truth stands on the plane z = 0 of world
            assert abs(joints[FEET, 2].min()) < 0.03, f"frame {index}: lowest foot {joints[FEET, 2].min()}"


def assert_zero_padding(messages, types, store) -> None:
    """rosbags re-encodes each decoded message into a zero-filled buffer: equal bytes mean the
    stored message had nothing but zeros in its padding."""
    for topic, entries in messages.items():
        for index, (_, msg, raw) in enumerate(entries):
            again = bytes(store.serialize_cdr(msg, types[topic]))
            assert again == raw, f"{topic} message {index}: bytes differ from a zero-padded encoding"


@pytest.fixture(scope="module", params=COMMITTED)
def committed(request):
    path = BAGS / request.param
    assert path.is_file(), f"{path} missing: make it with the command in bags/README.md"
    return read_rosbags(path)


def test_committed_bag_people_upright_in_world(committed):
    messages, types, _ = committed
    assert types["/tf_static"] == "tf2_msgs/msg/TFMessage"
    assert_upright(messages, "/ground_truth/joints", on_ground=True)
    # The camera's own frames follow REP-103: the optical frame under camera_link.
    frames = {t.child_frame_id: t.header.frame_id for _, m, _ in messages["/tf_static"]
              for t in m.transforms}
    assert frames == {"camera_link": "world", "camera_optical_frame": "camera_link"}
    assert {m.header.frame_id for _, m, _ in messages["/camera_info"]} == {"camera_optical_frame"}


def test_committed_bag_has_zero_padding(committed):
    assert_zero_padding(*committed)


def test_make_bag_output_upright_and_zero_padded(tmp_path):
    out = tmp_path / "walk.mcap"
    done = subprocess.run([sys.executable, "-m", "mfpm_ros.bags.make_bag", "--sequence", "Running",
                           "--seconds", "0.3", "--input-type", "pose_array", "--view-deg", "140",
                           "-o", str(out)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    messages, types, store = read_rosbags(out)
    assert_upright(messages, "/ground_truth/joints", on_ground=True)
    assert_zero_padding(messages, types, store)


# --------------------------------------------------------------------------- mfpm_replay

@pytest.fixture(scope="module")
def leave_replays(tmp_path_factory):
    """bags/leave.mcap replayed twice by the mfpm_replay command."""
    out = tmp_path_factory.mktemp("leave")
    paths = []
    for name in ("a.mcap", "b.mcap"):
        done = subprocess.run([sys.executable, "-m", "mfpm_ros.bags.replay", str(BAGS / "leave.mcap"),
                               "-o", str(out / name)], capture_output=True, text=True, timeout=900)
        assert done.returncode == 0, done.stderr
        paths.append(out / name)
    return paths, read_rosbags(paths[0])


def test_replaying_twice_gives_identical_bytes(leave_replays):
    (first, second), _ = leave_replays
    assert first.read_bytes() == second.read_bytes()


def test_replay_output_upright_and_zero_padded(leave_replays):
    _, (messages, types, store) = leave_replays
    assert_upright(messages, "/mfpm/joints", on_ground=False)
    markers = {m.header.frame_id for _, array, _ in messages["/mfpm/markers"] for m in array.markers}
    assert markers == {"camera_optical_frame"}
    transforms = [t for _, msg, _ in messages["/tf_static"] for t in msg.transforms]
    world_from(transforms, "camera_optical_frame")      # the markers' chain resolves
    assert_zero_padding(messages, types, store)
    # No wall-clock figure in a reproducible output.
    keys = {kv.key for _, d, _ in messages["/diagnostics"] for s in d.status for kv in s.values}
    assert "frames_fitted" in keys and "fit_latency_mean_ms" not in keys


def _marker_states(arrays):
    """Per MarkerArray: (set of (ns, id) added, set deleted, DELETEALL present)."""
    states = []
    for _, array, _ in arrays:
        added = {(m.ns, m.id) for m in array.markers if m.action == MARKER_ADD}
        deleted = {(m.ns, m.id) for m in array.markers if m.action == MARKER_DELETE}
        states.append((added, deleted, any(m.action == MARKER_DELETEALL for m in array.markers)))
    return states


def test_a_person_who_leaves_is_deleted_the_frame_they_are_gone(leave_replays):
    _, (messages, _, _) = leave_replays
    states = _marker_states(messages["/mfpm/markers"])
    people = [len(msg.poses) // 25 for _, msg, _ in messages["/mfpm/joints"]]
    assert len(states) == len(people) == 75
    left = next(i for i in range(1, len(people)) if people[i] < people[i - 1])
    assert people[:left] == [2] * left and set(people[left:]) == {1}, people

    # What a viewer shows after each array: its markers minus deletions, plus additions.
    on_screen: set = set()
    for index, (added, deleted, delete_all) in enumerate(states):
        shown_before = set(on_screen)
        assert deleted <= shown_before, f"array {index} deletes markers that are not shown"
        on_screen = (set() if delete_all else on_screen - deleted) | added
        # Whoever is not in this frame's joints is not on screen after it: no ghosts.
        joints_ids = {ident for ns, ident in added if ns == "joints"}
        assert {ident for _, ident in on_screen} == joints_ids, f"array {index}"
        if index == left:
            gone = {ident for ns, ident in shown_before if ns == "joints"} - joints_ids
            assert len(gone) == 1
            (ident,) = gone
            # Every namespace of the track that ended, deleted explicitly in this very array.
            assert {("joints", ident), ("skeleton", ident), ("mesh", ident)} <= deleted
    assert left > 0


def test_mesh_goes_out_with_its_frames_joints_and_is_opaque(leave_replays):
    _, (messages, _, _) = leave_replays
    with_mesh = 0
    joints_stamps = [msg.header.stamp for _, msg, _ in messages["/mfpm/joints"]]
    for (_, array, _), stamp in zip(messages["/mfpm/markers"], joints_stamps):
        meshes = [m for m in array.markers if m.ns == "mesh" and m.action == MARKER_ADD]
        if not meshes:
            continue
        with_mesh += 1
        joint_ids = {m.id for m in array.markers if m.ns == "joints" and m.action == MARKER_ADD}
        for mesh in meshes:
            assert mesh.id in joint_ids                          # the same frame's fit
            assert (mesh.header.stamp.sec, mesh.header.stamp.nanosec) == (stamp.sec, stamp.nanosec)
            assert mesh.color.a == 1.0
    # 10 Hz of mesh in 30 Hz input: every third frame.
    assert with_mesh == pytest.approx(len(joints_stamps) / 3, abs=1)


def test_replay_of_a_bag_without_tf_puts_the_camera_where_it_is_told(tmp_path):
    """A bag recorded without /tf_static (an older recording, a user's camera): the output gets
    camera_link above the input's own frame, and world under it from --camera-height/-pitch."""
    from mfpm_ros.bags.mcap_io import BagWriter, open_bag

    source = open_bag(BAGS / "openpose_ros2.mcap")
    bare = tmp_path / "bare.mcap"
    with BagWriter(bare) as writer:
        for index, m in enumerate(source.messages(["/camera_info", "/keypoints"], decode=None)):
            if index >= 10:
                break
            writer.write(m.topic, m.raw, m.log_time_ns, m.type_name)
    out = tmp_path / "out.mcap"
    done = subprocess.run([sys.executable, "-m", "mfpm_ros.bags.replay", str(bare), "-o", str(out),
                           "--no-mesh", "--camera-height", "1.2", "--camera-pitch", "5"],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    messages, _, _ = read_rosbags(out)
    transforms = [t for _, msg, _ in messages["/tf_static"] for t in msg.transforms]
    camera = world_from(transforms, "camera_optical_frame")
    assert camera[2, 3] == pytest.approx(1.2)
    forward = camera[:3, :3] @ [0.0, 0.0, 1.0]          # the optical axis, 5 deg below level
    assert np.degrees(np.arcsin(-forward[2])) == pytest.approx(5.0)
    assert_upright(messages, "/mfpm/joints", on_ground=False)

    again = subprocess.run([sys.executable, "-m", "mfpm_ros.bags.replay", str(BAGS / "yolo.mcap"),
                            "-o", str(tmp_path / "x.mcap"), "--camera-height", "1.2"],
                           capture_output=True, text=True, timeout=120)
    assert again.returncode == 1 and "has its own /tf_static" in again.stderr


# --------------------------------------------------------------------------- the Foxglove layout

def test_foxglove_layout_shows_the_outputs_in_world():
    import json

    from mfpm_ros.ros.pipeline import TIMING_KEYS, PipelineStats
    from mfpm_ros.tools.demo import FOXGLOVE_LAYOUT

    assert FOXGLOVE_LAYOUT == REPO / "docs" / "foxglove_layout.json"
    layout = json.loads(FOXGLOVE_LAYOUT.read_text())
    panels = layout["configById"]

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)
    [three_d] = [config for name, config in panels.items() if name.startswith("3D!")]
    assert three_d["followTf"] == "world"
    assert {"/mfpm/markers", "/mfpm/joints"} <= set(three_d["topics"])
    assert three_d["topics"]["/mfpm/markers"]["visible"]
    # The plotted keys are the fit latencies the node's /diagnostics carries.
    [plot] = [config for name, config in panels.items() if name.startswith("Plot!")]
    plotted = {path["value"].split('key=="')[1].split('"')[0] for path in plot["paths"]}
    assert plotted == set(TIMING_KEYS) <= set(PipelineStats().summary())
    assert all(path["value"].startswith("/diagnostics.status[0].values[:]") for path in plot["paths"])


# --------------------------------------------------------------------------- the picture

def test_picture_of_moments_draws_meshes_on_the_ground(tmp_path):
    from mfpm_ros.bench.figure import Moment, PersonView, _simplified, draw_moments
    from mfpm_ros.bench.synth import make_sequence
    from msg_adapters.frames import transform_points, world_from_optical

    seq = make_sequence("leave", people=2, seconds=0.1)
    world = world_from_optical(seq.camera_height_m, seq.camera_pitch_rad)
    frame = seq.frames[0]
    meshes = [vertices[seq.faces] for vertices in seq.vertices(0)]
    # The drawing mesh: far fewer triangles, the same body (extent within 4 cm).
    simple = _simplified(meshes[0])
    assert len(simple) < len(meshes[0]) / 4
    for a, b in ((meshes[0].reshape(-1, 3), simple.reshape(-1, 3)),):
        assert np.abs(a.min(0) - b.min(0)).max() < 0.04 and np.abs(a.max(0) - b.max(0)).max() < 0.04
    # In world the true people stand on z = 0 with the head at a person's height.
    body = transform_points(world, meshes[0].reshape(-1, 3))
    assert abs(body[:, 2].min()) < 0.05 and 1.4 < body[:, 2].max() < 2.1
    camera = seq.fit_camera
    people = [PersonView(joints=j, colour=(0.3, 0.5, 0.9), triangles=m, truth=j)
              for j, m in zip(frame.joints3d, meshes)]
    moment = Moment("t = 0", world, people, list(frame.keypoints),
                    (camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height))
    path = draw_moments([moment, moment], tmp_path / "sheet.png", title="test")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
