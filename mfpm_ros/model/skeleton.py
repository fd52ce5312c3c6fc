"""SMPL's skeleton: the 24 joint names and the kinematic tree, the one table every module uses.

SMPL, SMPL-H and SMPL-X share these 24 body joints (SMPL-H/X add hands and a face on top), and
the shipped open model is built in the same order, so a parameter vector means the same thing for
every model the project loads.
"""
from __future__ import annotations

SMPL_JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hand", "right_hand",
)
NUM_JOINTS = len(SMPL_JOINT_NAMES)
#: parent of each joint (the pelvis is the root, -1); parents precede their children
SMPL_PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(SMPL_JOINT_NAMES)}


def mirrored_joint(name: str) -> str:
    """The joint on the other side of the body (``left_knee`` <-> ``right_knee``); a central
    joint is its own mirror image."""
    if name.startswith("left_"):
        return "right_" + name[5:]
    if name.startswith("right_"):
        return "left_" + name[6:]
    return name


__all__ = ["SMPL_JOINT_NAMES", "NUM_JOINTS", "SMPL_PARENTS", "JOINT_INDEX", "mirrored_joint"]
