"""The keypoint maps put each keypoint where it belongs on the rest open model (SMPL's rest
frame: y up, facing +z, the body's left is +x), and the three layouts agree on shared names."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from mfpm_ros.model.body_model import load_body_model
from mfpm_ros.model.forward import KeypointForward
from mfpm_ros.model.keypoints import (
    BODY25_BONES, END_POINTS, HEAD_POINTS, KEYPOINT_SOURCES, LAYOUTS, TORSO_POINTS,
    keypoint_index, keypoint_mask, keypoint_names_to_index, keypoint_regressor,
    keypoint_rotation_joints, layout_for_count, regress_keypoints)
from test_body_model import synthetic_smpl_arrays, write_npz

X, Y, Z = 0, 1, 2


@pytest.fixture(scope="module")
def model():
    return load_body_model()


@pytest.fixture(scope="module")
def rest(model):
    """name -> (3,) rest position of every BODY_25 keypoint, and the rest joints."""
    fast = KeypointForward(model)
    zeros = [torch.zeros(1, n) for n in (model.num_betas, 3, 69, 3)]
    with torch.no_grad():
        out = fast(*zeros)
    points = regress_keypoints(keypoint_regressor(model, "body25"), out.joints, out.landmarks)
    assert points.shape == (1, 25, 3)
    named = dict(zip(LAYOUTS["body25"], points[0].numpy()))
    joints = {name: out.joints[0, i].numpy() for i, name in enumerate(model.joint_names)}
    return named, joints


def test_head_points(rest):
    p, joints = rest
    head, neck = joints["head"], joints["neck"]
    assert p["nose"][Z] > head[Z] + 0.05                 # in front of the head
    assert abs(p["nose"][X]) < 0.01                      # on the midline
    assert neck[Y] < p["nose"][Y] < head[Y] + 0.15       # at head height
    for side, sign in (("left", 1), ("right", -1)):
        eye, ear = p[f"{side}_eye"], p[f"{side}_ear"]
        assert sign * eye[X] > 0.015                     # the left eye on the left (+x)
        assert sign * ear[X] > sign * eye[X] + 0.02      # ears further out than the eyes
        assert eye[Y] > p["nose"][Y]                     # eyes above the nose tip
        assert eye[Z] > ear[Z] + 0.03                    # ears behind the eyes
        assert p["nose"][Z] > eye[Z]                     # the nose sticks out furthest
    assert np.allclose(p["left_eye"] * [-1, 1, 1], p["right_eye"], atol=0.01)  # symmetric


def test_feet_points(rest):
    p, _ = rest
    for side, sign in (("left", 1), ("right", -1)):
        ankle = p[f"{side}_ankle"]
        heel, big, small = p[f"{side}_heel"], p[f"{side}_big_toe"], p[f"{side}_small_toe"]
        assert heel[Z] < ankle[Z] - 0.02                 # heels behind the ankles
        assert big[Z] > ankle[Z] + 0.10 and small[Z] > ankle[Z] + 0.08  # toes in front
        for point in (heel, big, small):
            assert point[Y] < ankle[Y]                   # all below the ankle
            assert sign * point[X] > 0.05                # on that side of the body
        assert sign * small[X] > sign * big[X]           # the big toe on the inside


def test_joint_blends(rest):
    p, joints = rest
    assert np.allclose(p["neck"], (p["left_shoulder"] + p["right_shoulder"]) / 2, atol=1e-6)
    assert p["right_shoulder"][X] < p["neck"][X] < p["left_shoulder"][X]
    assert np.allclose(p["mid_hip"], (p["left_hip"] + p["right_hip"]) / 2, atol=1e-6)
    assert np.allclose(p["left_shoulder"], joints["left_shoulder"])
    assert np.allclose(p["right_knee"], joints["right_knee"])
    # T-pose: arms horizontal, the body's left at +x
    assert p["left_wrist"][X] > p["left_elbow"][X] > p["left_shoulder"][X] > 0
    assert abs(p["left_wrist"][Y] - p["left_shoulder"][Y]) < 0.05


def test_layouts_agree_on_shared_names(model):
    body25 = keypoint_regressor(model, "body25")
    for layout in ("coco17", "coco18"):
        regressor = keypoint_regressor(model, layout)
        for row, name in enumerate(LAYOUTS[layout]):
            assert torch.equal(regressor[row], body25[keypoint_index("body25", name)]), name


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_regressor_rows_are_convex_blends(model, layout):
    regressor = keypoint_regressor(model, layout)
    assert regressor.shape == (len(LAYOUTS[layout]), 24 + len(model.landmarks))
    assert (regressor >= 0).all()
    assert torch.allclose(regressor.sum(1), torch.ones(len(LAYOUTS[layout])))
    assert keypoint_mask(model, layout).all()


def test_layout_tables():
    assert len(LAYOUTS["body25"]) == 25 and len(LAYOUTS["coco17"]) == 17
    assert len(LAYOUTS["coco18"]) == 18
    assert LAYOUTS["coco18"] == tuple(n for n in LAYOUTS["body25"]
                                      if n not in ("mid_hip",) and "toe" not in n
                                      and "heel" not in n)
    assert [layout_for_count(k) for k in (25, 17, 18, 24, 0)] == [
        "body25", "coco17", "coco18", None, None]
    for layout, names in LAYOUTS.items():
        assert len(set(names)) == len(names)
        assert set(names) <= set(KEYPOINT_SOURCES)
        for group in (HEAD_POINTS, TORSO_POINTS, END_POINTS):
            indices = keypoint_names_to_index(layout, group)
            assert [names[i] for i in indices] == list(group)
    assert keypoint_names_to_index("coco17", ("neck", "nose"), skip_missing=True) == [0]
    with pytest.raises(ValueError, match="neck"):
        keypoint_names_to_index("coco17", ("neck",))
    with pytest.raises(ValueError, match="unknown keypoint layout"):
        keypoint_regressor(load_body_model(), "halpe26")


def test_body25_bones_form_one_tree():
    children = [child for _, child in BODY25_BONES]
    assert len(BODY25_BONES) == 24 and sorted(children) == sorted(set(children))
    assert set(children) | {1} == set(range(25))      # every keypoint but the neck is a child
    names = LAYOUTS["body25"]
    assert (names.index("neck"), names.index("nose")) in BODY25_BONES
    assert (names.index("left_ankle"), names.index("left_heel")) in BODY25_BONES


def test_rotation_joints(model):
    joints = keypoint_rotation_joints("body25")
    assert len(joints) == 25 and all(0 <= j < 24 for j in joints)
    names = LAYOUTS["body25"]
    by_name = dict(zip(names, (model.joint_names[j] for j in joints)))
    assert by_name["nose"] == "head" and by_name["mid_hip"] == "pelvis"
    assert by_name["left_elbow"] == "left_elbow" and by_name["right_heel"] == "right_ankle"
    assert by_name["left_big_toe"] == "left_foot"


def test_model_without_landmarks(tmp_path):
    """A mesh smplx has no vertex ids for: joint keypoints work, landmark ones are reported."""
    model = load_body_model(write_npz(tmp_path / "small.npz", synthetic_smpl_arrays(seed=31)))
    assert model.landmarks == {}
    with pytest.raises(ValueError, match="no landmark 'nose'"):
        keypoint_regressor(model, "coco17")
    regressor = keypoint_regressor(model, "coco17", allow_missing=True)
    mask = keypoint_mask(model, "coco17")
    assert regressor.shape == (17, 24)
    assert not mask[:5].any() and mask[5:].all()
    assert torch.allclose(regressor[mask].sum(1), torch.ones(12))
    assert not regressor[~mask].any()
