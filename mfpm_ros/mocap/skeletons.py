"""How the joints of a BVH rig map onto the body model: one table per release, by joint name.

A table lists *targets*: 3D points the mocap gives every frame, each carried by one SMPL joint.
The retargeting places each target at ``J_j + R_j o`` (SMPL joint j's position and world
rotation, and an offset ``o`` in that joint's frame learned per clip), so a mocap joint that
does not sit where SMPL's does (CMU's pelvis, spine, neck and head joints) costs nothing, and
a point away from the joint (a toe tip, an eye) fixes the joint's rotation about its bone.

Kinds of target, by how far the learned offset may go (prior sd of each offset component):

* ``joint``: the same anatomical joint centre on both skeletons (shoulder, elbow, wrist, hip,
  knee, ankle): 2 cm [ours: the spread of joint-centre definitions between mocap skeletons and
  SMPL's regressor]. These 12 limb joints (plus their mid-points for BODY_25's neck and
  mid-hip) are the ground truth the real-motion benchmark scores against.
* ``torso``: a joint placed differently (CMU's root sits above the hip joints, its spine and
  neck joints are spaced unlike SMPL's): 8 cm.
* ``marker``: any other point rigid with the carrying joint: 30 cm (free; started from a
  closed-form fit).

A target is a BVH joint or End Site (its position), or a *virtual marker* ``(joint, vector)``:
the point ``vector`` metres from a BVH joint along that joint's own axes at rest. BVH rest
frames are aligned with the world, so ``(0, 0, 0.08)`` is 8 cm in front of a joint of a rig that
faces +z: it turns the mocap joint's rotation (CMU's head and hand orientation) into a point.

Both cgspeed conversions face +z at rest with y up and +x the character's left, as SMPL does.
For other BVH data, :func:`release_for` falls back to ``None`` and the caller reports the rig's
joint names; add a table here (and a ``--bvh-scale`` for its unit).
"""
from __future__ import annotations

from dataclasses import dataclass

from .bvh import BVHSkeleton

__all__ = ["Target", "Release", "RELEASES", "release_for", "OFFSET_SD_M", "LIMB_JOINTS"]

OFFSET_SD_M = {"joint": 0.02, "torso": 0.08, "marker": 0.30}

# SMPL names of the 12 limb joints that are mocap joint centres on every release
LIMB_JOINTS = ("left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
               "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist",
               "right_wrist")


@dataclass(frozen=True)
class Target:
    smpl: str                                    # SMPL joint carrying the point
    bvh: str                                     # BVH joint or End Site name
    kind: str                                    # 'joint' | 'torso' | 'marker'
    vector_m: tuple[float, float, float] | None = None   # virtual marker, in bvh's frame

    @property
    def label(self) -> str:
        return self.bvh if self.vector_m is None else f"{self.bvh}+{self.vector_m}"


@dataclass(frozen=True)
class Release:
    name: str                      # short id used in files and reports
    description: str
    metres_per_unit: float
    root: str                      # (root, first child) identify the rig
    first_child: str
    first_frame_is_rest: bool      # an added T-pose frame 0, not captured motion
    targets: tuple[Target, ...]
    # (SMPL joint, BVH joint whose rotation turns the same segment, BVH joint the segment
    # points at, or None): the retargeting's starting pose (retarget.initial_pose)
    rotations: tuple[tuple[str, str, str | None], ...] = ()

    def limb_target(self, smpl_joint: str) -> Target:
        return next(t for t in self.targets if t.smpl == smpl_joint and t.kind == "joint")


def _rotation_sides(rows):
    out = []
    for smpl, bvh, toward in rows:
        if "{s}" in smpl:
            for k, side in enumerate(("left", "right")):
                out.append((smpl.format(s=side), bvh[k], None if toward is None else toward[k]))
        else:
            out.append((smpl, bvh, toward))
    return tuple(out)


def _sides(rows):
    """Expand rows with '{L}'/'{R}'-style templates into left and right targets."""
    out = []
    for smpl, bvh, kind, vector in rows:
        if "{s}" in smpl:
            for side, names in (("left", bvh[0]), ("right", bvh[1])):
                vec = None if vector is None else (
                    (vector[0] if side == "left" else -vector[0]), vector[1], vector[2])
                out.append(Target(smpl.format(s=side), names, kind, vec))
        else:
            out.append(Target(smpl, bvh, kind, vector))
    return tuple(out)


# cgspeed's MotionBuilder-friendly release (Bruce Hahne, 2010) of the CMU ASF/AMC data: 31
# joints, the subject's own bone lengths in CMU's ASF unit (1/0.45 inch).
CMU_MOTIONBUILDER = Release(
    name="cmu-mb",
    description="cgspeed MotionBuilder-friendly BVH of CMU mocap (31 joints)",
    metres_per_unit=0.0254 / 0.45,
    root="Hips", first_child="LHipJoint", first_frame_is_rest=True,
    targets=_sides((
        ("pelvis", "Hips", "torso", None),
        ("spine2", "Spine", "torso", None),
        ("spine3", "Spine1", "torso", None),
        ("neck", "Neck1", "torso", None),
        ("head", "Head", "torso", None),
        ("head", "Head_End", "marker", None),
        ("head", "Head", "marker", (0.0, 0.0, 0.10)),          # the face's direction
        ("{s}_hip", ("LeftUpLeg", "RightUpLeg"), "joint", None),
        ("{s}_knee", ("LeftLeg", "RightLeg"), "joint", None),
        ("{s}_ankle", ("LeftFoot", "RightFoot"), "joint", None),
        ("{s}_foot", ("LeftToeBase", "RightToeBase"), "torso", None),
        ("{s}_foot", ("LeftToeBase_End", "RightToeBase_End"), "marker", None),
        ("{s}_shoulder", ("LeftArm", "RightArm"), "joint", None),
        ("{s}_elbow", ("LeftForeArm", "RightForeArm"), "joint", None),
        ("{s}_wrist", ("LeftHand", "RightHand"), "joint", None),
        # CMU's hand segment: along the hand, and towards the thumb (forward at rest)
        ("{s}_wrist", ("LeftHand", "RightHand"), "marker", (0.08, 0.0, 0.0)),
        ("{s}_wrist", ("LeftHand", "RightHand"), "marker", (0.0, 0.0, 0.05)),
    )),
    rotations=_rotation_sides((
        ("pelvis", "Hips", None),
        ("spine1", "LowerBack", "Spine"),
        ("spine2", "Spine", "Spine1"),
        ("spine3", "Spine1", "Neck1"),
        ("neck", "Neck", "Head"),
        ("head", "Head", None),
        ("{s}_collar", ("LeftShoulder", "RightShoulder"), ("LeftArm", "RightArm")),
        ("{s}_shoulder", ("LeftArm", "RightArm"), ("LeftForeArm", "RightForeArm")),
        ("{s}_elbow", ("LeftForeArm", "RightForeArm"), ("LeftHand", "RightHand")),
        ("{s}_wrist", ("LeftHand", "RightHand"), ("LeftHandIndex1", "RightHandIndex1")),
        ("{s}_hip", ("LeftUpLeg", "RightUpLeg"), ("LeftLeg", "RightLeg")),
        ("{s}_knee", ("LeftLeg", "RightLeg"), ("LeftFoot", "RightFoot")),
        ("{s}_ankle", ("LeftFoot", "RightFoot"), ("LeftToeBase", "RightToeBase")),
        ("{s}_foot", ("LeftToeBase", "RightToeBase"), ("LeftToeBase_End", "RightToeBase_End")),
    )))

# cgspeed's Daz-friendly, hip-corrected release (2010): CMU motion retargeted by MotionBuilder
# onto Daz's Aiko3 character, 43 joints, one fixed skeleton, 1 unit = 1 cm.
CMU_DAZ = Release(
    name="cmu-daz",
    description="cgspeed Daz-friendly BVH of CMU mocap (43 joints, Aiko3 rig)",
    metres_per_unit=0.01,
    root="hip", first_child="abdomen", first_frame_is_rest=True,
    targets=_sides((
        ("pelvis", "hip", "torso", None),
        ("spine2", "abdomen", "torso", None),
        ("spine3", "chest", "torso", None),
        ("neck", "neck", "torso", None),
        ("head", "head", "torso", None),
        ("head", "leftEye", "marker", None),
        ("head", "rightEye", "marker", None),
        ("{s}_hip", ("lThigh", "rThigh"), "joint", None),
        ("{s}_knee", ("lShin", "rShin"), "joint", None),
        ("{s}_ankle", ("lFoot", "rFoot"), "joint", None),
        ("{s}_ankle", ("lFoot_End", "rFoot_End"), "marker", None),
        ("{s}_shoulder", ("lShldr", "rShldr"), "joint", None),
        ("{s}_elbow", ("lForeArm", "rForeArm"), "joint", None),
        ("{s}_wrist", ("lHand", "rHand"), "joint", None),
        # knuckle of the middle finger and base of the thumb: rigid with the hand
        ("{s}_wrist", ("lMid1", "rMid1"), "marker", None),
        ("{s}_wrist", ("lThumb1", "rThumb1"), "marker", None),
    )),
    rotations=_rotation_sides((
        ("pelvis", "hip", None),
        ("spine1", "abdomen", "chest"),
        ("spine3", "chest", "neck"),
        ("neck", "neck", "head"),
        ("head", "head", None),
        ("{s}_collar", ("lCollar", "rCollar"), ("lShldr", "rShldr")),
        ("{s}_shoulder", ("lShldr", "rShldr"), ("lForeArm", "rForeArm")),
        ("{s}_elbow", ("lForeArm", "rForeArm"), ("lHand", "rHand")),
        ("{s}_wrist", ("lHand", "rHand"), ("lMid1", "rMid1")),
        ("{s}_hip", ("lThigh", "rThigh"), ("lShin", "rShin")),
        ("{s}_knee", ("lShin", "rShin"), ("lFoot", "rFoot")),
        ("{s}_ankle", ("lFoot", "rFoot"), ("lFoot_End", "rFoot_End")),
    )))

RELEASES: dict[str, Release] = {r.name: r for r in (CMU_MOTIONBUILDER, CMU_DAZ)}


def release_for(skeleton: BVHSkeleton) -> Release | None:
    """The release whose rig this is (root name and first child), or None."""
    if len(skeleton.names) < 2:
        return None
    key = (skeleton.names[0], skeleton.names[1])
    for release in RELEASES.values():
        if (release.root, release.first_child) == key:
            names = [t.bvh for t in release.targets] + [
                n for row in release.rotations for n in row[1:] if n is not None]
            missing = [n for n in names if n not in skeleton.index]
            return None if missing else release
    return None
