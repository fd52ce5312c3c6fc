"""2D keypoint layouts and their maps onto a body model.

A detector keypoint is, on the model, one of three things:

* a model joint (shoulders, elbows, wrists, hips, knees, ankles: SMPLify's usual SMPL<->OpenPose
  correspondence);
* a fixed blend of joints: OpenPose's ``neck`` is the midpoint of the two shoulders and
  ``mid_hip`` the midpoint of the two hips (that is how OpenPose derived them when training on
  COCO, which has neither);
* a surface landmark of the model (nose, eyes, ears, toes, heels): a fixed blend of mesh
  vertices, read from the model (:attr:`BodyModel.landmarks`).

:func:`keypoint_regressor` turns a layout into one matrix ``R (K, 24+L)`` so that
``keypoints = R @ [joints (24); landmarks (L)]``, with the landmarks in
``KeypointForward``'s default order (the model's own order).
"""
from __future__ import annotations

from typing import Sequence

import torch

from .body_model import SMPL_JOINT_NAMES, BodyModel

__all__ = [
    "LAYOUTS", "HEAD_POINTS", "TORSO_POINTS", "END_POINTS", "BODY25_BONES", "KEYPOINT_SOURCES",
    "KEYPOINT_ROTATION_JOINT", "layout_for_count", "keypoint_index", "keypoint_names_to_index",
    "keypoint_regressor", "keypoint_mask", "keypoint_rotation_joints", "regress_keypoints",
]

LAYOUTS: dict[str, tuple[str, ...]] = {
    # OpenPose BODY_25
    "body25": (
        "nose", "neck", "right_shoulder", "right_elbow", "right_wrist", "left_shoulder",
        "left_elbow", "left_wrist", "mid_hip", "right_hip", "right_knee", "right_ankle",
        "left_hip", "left_knee", "left_ankle", "right_eye", "left_eye", "right_ear", "left_ear",
        "left_big_toe", "left_small_toe", "left_heel", "right_big_toe", "right_small_toe",
        "right_heel",
    ),
    # MS-COCO 17 (also YOLO-pose, MMPose, ...)
    "coco17": (
        "nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder",
        "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip",
        "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    ),
    # OpenPose COCO-18
    "coco18": (
        "nose", "neck", "right_shoulder", "right_elbow", "right_wrist", "left_shoulder",
        "left_elbow", "left_wrist", "right_hip", "right_knee", "right_ankle", "left_hip",
        "left_knee", "left_ankle", "right_eye", "left_eye", "right_ear", "left_ear",
    ),
}

# The MFPM head term's five feature points, the torso joints of the initial-pose stage and the
# end joints (wrists, ankles) of the orientation term E_o, as the paper defines them.
HEAD_POINTS = ("nose", "left_eye", "right_eye", "left_ear", "right_ear")
TORSO_POINTS = ("left_shoulder", "right_shoulder", "left_hip", "right_hip")
END_POINTS = ("left_wrist", "right_wrist", "left_ankle", "right_ankle")

# (parent, child) BODY_25 index pairs: OpenPose's drawn skeleton (without the ear-shoulder
# pairs it draws only for display)
BODY25_BONES: tuple[tuple[int, int], ...] = (
    (1, 8), (1, 2), (1, 5), (2, 3), (3, 4), (5, 6), (6, 7), (8, 9), (9, 10), (10, 11),
    (8, 12), (12, 13), (13, 14), (1, 0), (0, 15), (15, 17), (0, 16), (16, 18),
    (14, 19), (19, 20), (14, 21), (11, 22), (22, 23), (11, 24),
)

# keypoint -> ((source, weight), ...): a source is an SMPL joint name or a landmark name
KEYPOINT_SOURCES: dict[str, tuple[tuple[str, float], ...]] = {
    **{name: ((name, 1.0),) for name in (
        "right_shoulder", "right_elbow", "right_wrist", "left_shoulder", "left_elbow",
        "left_wrist", "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee",
        "left_ankle")},
    "neck": (("left_shoulder", 0.5), ("right_shoulder", 0.5)),
    "mid_hip": (("left_hip", 0.5), ("right_hip", 0.5)),
    **{name: ((name, 1.0),) for name in (
        "nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_big_toe",
        "left_small_toe", "left_heel", "right_big_toe", "right_small_toe", "right_heel")},
}

# keypoint -> the SMPL joint whose global rotation orients it (a PoseArray's orientations):
# a limb keypoint takes the joint at that place (its rotation turns the bone leaving it), the
# face points the head, the toes the foot, the heels the ankle, mid-hip the pelvis.
KEYPOINT_ROTATION_JOINT: dict[str, str] = {
    "nose": "head", "left_eye": "head", "right_eye": "head", "left_ear": "head",
    "right_ear": "head", "neck": "neck", "mid_hip": "pelvis",
    "left_big_toe": "left_foot", "left_small_toe": "left_foot", "left_heel": "left_ankle",
    "right_big_toe": "right_foot", "right_small_toe": "right_foot", "right_heel": "right_ankle",
    **{name: name for name in (
        "right_shoulder", "right_elbow", "right_wrist", "left_shoulder", "left_elbow",
        "left_wrist", "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee",
        "left_ankle")},
}

_LAYOUT_BY_COUNT = {len(names): layout for layout, names in LAYOUTS.items()}


def layout_for_count(count: int) -> str | None:
    """25 -> 'body25', 17 -> 'coco17', 18 -> 'coco18', anything else -> None."""
    return _LAYOUT_BY_COUNT.get(int(count))


def _names(layout: str) -> tuple[str, ...]:
    try:
        return LAYOUTS[layout]
    except KeyError:
        raise ValueError(f"unknown keypoint layout {layout!r}; known: {sorted(LAYOUTS)}") from None


def keypoint_index(layout: str, name: str) -> int:
    """Position of keypoint ``name`` in ``layout``."""
    names = _names(layout)
    try:
        return names.index(name)
    except ValueError:
        raise ValueError(f"layout {layout!r} has no keypoint {name!r}") from None


def keypoint_names_to_index(layout: str, names: Sequence[str], *, skip_missing: bool = False
                            ) -> list[int]:
    """Positions of ``names`` in ``layout`` (e.g. HEAD_POINTS in 'coco17'); with
    ``skip_missing`` names the layout lacks are left out instead of raising."""
    available = _names(layout)
    if skip_missing:
        return [available.index(n) for n in names if n in available]
    return [keypoint_index(layout, n) for n in names]


def _columns(model: BodyModel, landmark_names: Sequence[str]) -> dict[str, int]:
    columns = {name: i for i, name in enumerate(SMPL_JOINT_NAMES)}
    columns.update({name: len(SMPL_JOINT_NAMES) + i for i, name in enumerate(landmark_names)})
    return columns


def keypoint_mask(model: BodyModel, layout: str,
                  landmark_names: Sequence[str] | None = None) -> torch.Tensor:
    """(K,) bool: which keypoints of ``layout`` this model can produce (a model without
    landmark vertices, e.g. an unknown mesh, has no face or foot points)."""
    landmark_names = tuple(model.landmarks) if landmark_names is None else tuple(landmark_names)
    columns = _columns(model, landmark_names)
    return torch.tensor([all(source in columns for source, _ in KEYPOINT_SOURCES[name])
                         for name in _names(layout)])


def keypoint_regressor(model: BodyModel, layout: str,
                       landmark_names: Sequence[str] | None = None, *,
                       allow_missing: bool = False) -> torch.Tensor:
    """(K, 24+L) matrix R with ``keypoints (K,3) = R @ [joints (24,3); landmarks (L,3)]``.

    ``landmark_names``: the landmark order of the points it multiplies (default: the model's
    order, as ``KeypointForward`` produces them). A keypoint whose landmark the model lacks
    raises ValueError, or with ``allow_missing`` gets a zero row (see :func:`keypoint_mask`).
    Every other row is non-negative and sums to 1. Dtype and device of the model.
    """
    landmark_names = tuple(model.landmarks) if landmark_names is None else tuple(landmark_names)
    columns = _columns(model, landmark_names)
    names = _names(layout)
    regressor = torch.zeros(len(names), len(SMPL_JOINT_NAMES) + len(landmark_names),
                            dtype=model.dtype, device=model.device)
    for row, name in enumerate(names):
        sources = KEYPOINT_SOURCES[name]
        missing = [source for source, _ in sources if source not in columns]
        if missing:
            if allow_missing:
                continue
            raise ValueError(f"model {model.name!r} has no landmark {missing[0]!r} for keypoint "
                             f"{name!r} of layout {layout!r} (its landmarks: {landmark_names})")
        for source, weight in sources:
            regressor[row, columns[source]] += weight
    return regressor


def regress_keypoints(regressor: torch.Tensor, joints: torch.Tensor,
                      landmarks: torch.Tensor) -> torch.Tensor:
    """Keypoints (B,K,3) from a (K,24+L) regressor, joints (B,24,3) and landmarks (B,L,3)
    (e.g. a ForwardOutput's); the BODY_25 3D joints are this with the 'body25' regressor."""
    return regressor @ torch.cat([joints, landmarks], dim=1)


def keypoint_rotation_joints(layout: str = "body25") -> tuple[int, ...]:
    """For each keypoint of ``layout``, the SMPL joint index whose global rotation represents
    its orientation (``ForwardOutput.rotations[:, index]``)."""
    return tuple(SMPL_JOINT_NAMES.index(KEYPOINT_ROTATION_JOINT[name]) for name in _names(layout))
