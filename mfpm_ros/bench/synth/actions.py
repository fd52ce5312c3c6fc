"""The eleven actions (named after MPI-INF-3DHP's, see the package docstring) as keyframes, and the
sequence names."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ACTIONS: tuple[str, ...] = ("Forward", "Rolling", "Chatting", "Sitting", "Walking", "Working",
                            "Boxing", "Batting", "Crouch", "Turn right", "Running")
SEQUENCES: tuple[str, ...] = ACTIONS + ("demo", "leave")
SETTINGS: tuple[str, ...] = ("same-model", "mismatch")


def mirror_euler(e: np.ndarray) -> np.ndarray:
    """Mirror anatomical Euler angles across the sagittal plane: (a, b, c) -> (a, -b, -c)."""
    return e * np.array([1.0, -1.0, -1.0])


# ---------------------------------------------------------------------------------------------
# Actions: keyframes. Keys: plain SMPL joint name (one joint), "S:x" (left_x as written, right_x
# mirrored, same phase), "L:x" (left_x as written, right_x mirrored half a period later: gait),
# "root" (pelvis Euler added to the heading). Joints not keyed anywhere stay at STAND.

STAND = {"S:shoulder": (0, 0, -72), "S:elbow": (0, -12, 0), "S:knee": (3, 0, 0),
         "S:hip": (-2, 0, 2)}


@dataclass(frozen=True)
class Action:
    name: str
    period_s: float
    cyclic: bool
    keys: tuple                      # ((phase in [0,1), {key: (x,y,z) deg}), ...)
    locomotion: str = "none"        # none | circle | turn | forward
    speed_mps: float = 0.0           # circle speed, or forward excursion amplitude (m)
    turn_dps: float = 0.0            # turn rate (deg/s, negative = to the right)
    head_scale: float = 1.0          # head-turn amplitude factor
    default_seconds: float = 4.0


def _walk_keys(hip, knee, ankle, arm, elbow, lean, twist):
    """Gait cycle keyframes for the left limbs (right mirrored half a cycle later)."""
    return (
        (0.00, {"L:hip": (hip[0], 0, 2), "L:knee": (knee[0], 0, 0), "L:ankle": (ankle[0], 0, 0),
                "L:shoulder": (arm[1], 0, -75), "L:elbow": (0, elbow[0], 0),
                "spine1": (lean, -twist, 0), "root": (0, twist, 0)}),
        (0.15, {"L:hip": (hip[1], 0, 2), "L:knee": (knee[1], 0, 0), "L:ankle": (ankle[1], 0, 0)}),
        (0.40, {"L:hip": (hip[2], 0, 2), "L:knee": (knee[2], 0, 0), "L:ankle": (ankle[2], 0, 0)}),
        (0.55, {"L:hip": (hip[3], 0, 2), "L:knee": (knee[3], 0, 0), "L:ankle": (ankle[3], 0, 0),
                "L:shoulder": (arm[0], 0, -75), "L:elbow": (0, elbow[1], 0)}),
        (0.75, {"L:hip": (hip[4], 0, 2), "L:knee": (knee[4], 0, 0), "L:ankle": (ankle[4], 0, 0)}),
        (0.50, {"spine1": (lean, twist, 0), "root": (0, -twist, 0)}),
        (0.90, {"L:hip": (hip[5], 0, 2), "L:knee": (knee[5], 0, 0), "L:ankle": (ankle[5], 0, 0)}),
    )


ACTION_SPECS: dict[str, Action] = {a.name: a for a in (
    Action("Walking", 1.1, True, _walk_keys(
        hip=(-25, -20, 8, 12, -20, -30), knee=(5, 18, 5, 35, 62, 25),
        ankle=(-5, 8, -8, 10, 0, -5), arm=(-20, 15), elbow=(-15, -30), lean=3, twist=6),
        locomotion="circle", speed_mps=1.1, default_seconds=6.0),
    Action("Running", 0.7, True, _walk_keys(
        hip=(-40, -30, 10, 20, -35, -50), knee=(15, 35, 20, 60, 110, 60),
        ankle=(-5, 10, -10, 25, 5, -5), arm=(-40, 30), elbow=(-85, -100), lean=12, twist=10),
        locomotion="circle", speed_mps=2.8, default_seconds=4.0),
    Action("Forward", 4.0, True, (
        (0.00, {"S:hip": (-2, 0, 2), "S:knee": (3, 0, 0), "spine1": (0, 0, 0), "spine2": (0, 0, 0),
                "S:shoulder": (0, 0, -72), "S:elbow": (0, -12, 0), "left_hip": (-2, 0, 2),
                "right_hip": (-2, 0, -2)}),
        (0.30, {"left_hip": (-35, 0, 3), "left_knee": (30, 0, 0), "right_hip": (10, 0, -3),
                "spine1": (15, 0, 0), "spine2": (10, 0, 0), "S:shoulder": (0, -80, -20),
                "S:elbow": (0, -15, 0)}),
        (0.50, {"left_hip": (-40, 0, 3), "left_knee": (35, 0, 0), "right_hip": (12, 0, -3),
                "spine1": (25, 0, 0), "spine2": (15, 0, 0), "S:shoulder": (0, -90, -5),
                "S:elbow": (0, -5, 0)}),
        (0.75, {"left_hip": (-10, 0, 2), "left_knee": (10, 0, 0), "right_hip": (0, 0, -2),
                "spine1": (5, 0, 0), "spine2": (3, 0, 0), "S:shoulder": (0, -30, -60),
                "S:elbow": (0, -30, 0)}),
    ), locomotion="forward", speed_mps=0.35, default_seconds=4.0),
    Action("Rolling", 2.4, True, (
        (0.00, {"S:shoulder": (0, -70, -40), "spine1": (8, 0, 10), "spine2": (4, 0, 6),
                "root": (0, 0, -4), "S:elbow": (0, -5, 0)}),
        (0.25, {"S:shoulder": (0, -55, 35), "spine1": (-5, 0, 0), "spine2": (-3, 0, 0),
                "root": (3, 0, 0), "S:elbow": (0, -5, 0)}),
        (0.50, {"S:shoulder": (0, 0, 60), "spine1": (8, 0, -10), "spine2": (4, 0, -6),
                "root": (0, 0, 4), "S:elbow": (0, -5, 0)}),
        (0.75, {"S:shoulder": (0, 30, -25), "spine1": (15, 0, 0), "spine2": (8, 0, 0),
                "root": (-3, 0, 0), "S:elbow": (0, -10, 0)}),
    ), default_seconds=4.0),
    Action("Chatting", 6.0, True, (
        (0.00, {"right_shoulder": (0, 0, 70), "right_elbow": (0, 15, 0), "root": (0, 0, 0),
                "left_shoulder": (0, 0, -70), "left_elbow": (0, -15, 0), "left_hip": (-2, 0, 2)}),
        (0.20, {"right_shoulder": (-40, 10, 60), "right_elbow": (0, 80, 0), "root": (0, 12, 2),
                "left_hip": (-5, 0, 6)}),
        (0.40, {"right_shoulder": (-30, -20, 50), "right_elbow": (0, 60, 0),
                "left_shoulder": (-30, -15, -55), "left_elbow": (0, -70, 0), "root": (0, 0, 0)}),
        (0.60, {"right_shoulder": (0, 0, 72), "right_elbow": (0, 20, 0),
                "left_shoulder": (-45, -10, -55), "left_elbow": (0, -90, 0), "root": (0, -15, -2),
                "right_hip": (-5, 0, -6)}),
        (0.80, {"left_shoulder": (0, 0, -72), "left_elbow": (0, -15, 0), "root": (0, -5, 0),
                "right_shoulder": (-20, 0, 60), "right_elbow": (0, 100, 0)}),
    ), head_scale=1.3, default_seconds=6.0),
    Action("Sitting", 8.0, True, (
        (0.00, {"S:hip": (-88, 0, 6), "S:knee": (88, 0, 0), "S:ankle": (-5, 0, 0),
                "S:shoulder": (-35, -10, -68), "S:elbow": (0, -55, 0), "spine1": (-5, 0, 0)}),
        (0.25, {"left_knee": (70, 0, 0), "right_knee": (100, 0, 0), "spine1": (10, 0, 0),
                "spine2": (5, 5, 0), "left_shoulder": (-50, -20, -60), "left_elbow": (0, -80, 0)}),
        (0.50, {"S:hip": (-95, 0, 10), "S:knee": (95, 0, 0), "spine1": (20, 0, 0),
                "spine2": (10, 0, 0), "S:shoulder": (-45, -15, -65), "S:elbow": (0, -75, 0)}),
        (0.75, {"left_knee": (95, 0, 0), "right_knee": (65, 0, 0), "spine1": (0, 0, 5),
                "spine2": (0, -8, 0), "right_shoulder": (-60, 15, 55),
                "right_elbow": (0, 100, 0)}),
    ), default_seconds=5.0),
    Action("Working", 5.0, True, (
        (0.00, {"spine1": (18, 0, 0), "spine2": (10, 0, 0), "neck": (15, 0, 0),
                "S:shoulder": (-40, -25, -55), "S:elbow": (0, -70, 0), "S:hip": (-8, 0, 3),
                "S:knee": (8, 0, 0)}),
        (0.30, {"left_shoulder": (-55, -40, -45), "left_elbow": (0, -45, 0),
                "spine2": (10, 8, 0), "root": (0, 5, 0)}),
        (0.55, {"S:shoulder": (-40, -25, -55), "S:elbow": (0, -80, 0), "spine2": (12, 0, 0)}),
        (0.80, {"right_shoulder": (-55, 40, 45), "right_elbow": (0, 45, 0),
                "spine2": (10, -8, 0), "root": (0, -5, 0)}),
    ), head_scale=0.8, default_seconds=5.0),
    Action("Boxing", 2.0, True, (
        (0.00, {"left_hip": (-20, 0, 4), "right_hip": (10, 0, -6), "S:knee": (20, 0, 0),
                "S:shoulder": (-55, -10, -60), "S:elbow": (0, -115, 0), "spine2": (5, 0, 0),
                "root": (0, 20, 0)}),
        (0.20, {"left_shoulder": (-10, -85, -10), "left_elbow": (0, -10, 0), "root": (0, 10, 0),
                "spine2": (5, 10, 0)}),
        (0.40, {"S:shoulder": (-55, -10, -60), "S:elbow": (0, -115, 0), "root": (0, 20, 0),
                "spine2": (5, 0, 0)}),
        (0.60, {"right_shoulder": (-10, 85, 10), "right_elbow": (0, 10, 0), "root": (0, -5, 0),
                "spine2": (5, -15, 0), "right_hip": (15, 0, -6)}),
        (0.80, {"S:shoulder": (-55, -10, -60), "S:elbow": (0, -115, 0), "root": (0, 15, 0),
                "spine2": (5, 0, 0)}),
    ), default_seconds=4.0),
    Action("Batting", 3.0, True, (
        (0.00, {"S:hip": (-15, 0, 12), "S:knee": (20, 0, 0), "spine1": (10, -12, 0),
                "spine2": (5, -12, 0), "spine3": (0, -10, 0), "left_shoulder": (0, -95, -25),
                "left_elbow": (0, -20, 0), "right_shoulder": (-20, 30, 55),
                "right_elbow": (0, 100, 0), "root": (0, -10, 0)}),
        (0.35, {"spine1": (12, -15, 0), "spine2": (5, -15, 0), "spine3": (0, -12, 0),
                "root": (0, -15, 0), "right_shoulder": (-30, 40, 45), "right_elbow": (0, 110, 0)}),
        (0.50, {"spine1": (10, 5, 0), "spine2": (5, 5, 0), "spine3": (0, 5, 0),
                "left_shoulder": (0, -85, -10), "left_elbow": (0, -5, 0),
                "right_shoulder": (0, 80, 10), "right_elbow": (0, 40, 0), "root": (0, 10, 0)}),
        (0.65, {"spine1": (5, 15, 0), "spine2": (3, 15, 0), "spine3": (0, 12, 0),
                "left_shoulder": (0, -30, 20), "left_elbow": (0, -70, 0),
                "right_shoulder": (0, 100, 0), "right_elbow": (0, 30, 0), "root": (0, 35, 0),
                "right_hip": (5, -20, -5)}),
        (0.85, {"spine1": (8, 0, 0), "spine2": (4, 0, 0), "spine3": (0, 0, 0),
                "S:shoulder": (-20, -20, -60), "S:elbow": (0, -40, 0), "root": (0, 5, 0)}),
    ), default_seconds=4.5),
    Action("Crouch", 4.0, True, (
        (0.00, {"S:hip": (-5, 0, 5), "S:knee": (5, 0, 0), "S:ankle": (0, 0, 0),
                "spine1": (0, 0, 0), "S:shoulder": (0, 0, -70), "S:elbow": (0, -10, 0)}),
        (0.40, {"S:hip": (-105, 0, 15), "S:knee": (125, 0, 0), "S:ankle": (-20, 0, 0),
                "spine1": (25, 0, 0), "spine2": (10, 0, 0), "S:shoulder": (0, -80, -15),
                "S:elbow": (0, -20, 0)}),
        (0.60, {"S:hip": (-105, 0, 15), "S:knee": (125, 0, 0), "S:ankle": (-20, 0, 0),
                "spine1": (28, 0, 0), "spine2": (12, 0, 0), "S:shoulder": (-10, -70, -25),
                "S:elbow": (0, -40, 0)}),
    ), default_seconds=4.0),
    Action("Turn right", 0.9, True, (
        (0.00, {"L:hip": (-12, 0, 4), "L:knee": (10, 0, 0), "L:shoulder": (-8, 0, -72),
                "spine2": (0, -8, 0)}),
        (0.25, {"L:hip": (-15, 0, 4), "L:knee": (35, 0, 0)}),
        (0.50, {"L:hip": (5, 0, 4), "L:knee": (5, 0, 0), "L:shoulder": (8, 0, -72),
                "spine2": (0, -8, 0)}),
        (0.75, {"L:hip": (0, 0, 4), "L:knee": (8, 0, 0)}),
    ), locomotion="turn", turn_dps=-75.0, head_scale=0.8, default_seconds=4.0),
)}

DEFAULT_SECONDS: dict[str, float] = {**{a: s.default_seconds for a, s in ACTION_SPECS.items()},
                                     "demo": 10.0, "leave": 2.5}


def canonical_name(name: str) -> str:
    """'turn_right' / 'TURN-RIGHT' / 'Turn right' -> 'Turn right'; raises ValueError if unknown."""
    key = name.strip().lower().replace("_", " ").replace("-", " ")
    for s in SEQUENCES:
        if s.lower() == key:
            return s
    raise ValueError(f"unknown sequence '{name}'; choose from {', '.join(SEQUENCES)}")


def action_slug(name: str) -> str:
    """'Turn right' -> 'turn_right' (for file names and JSON keys that must not hold spaces)."""
    return canonical_name(name).lower().replace(" ", "_")


def expand_keys(action: Action) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Keyframes -> per joint name (incl. 'root'): (knots (n,) phase, values (n,3) deg)."""
    per: dict[str, dict[float, np.ndarray]] = {}

    def put(joint, phase, val):
        per.setdefault(joint, {})[round(phase % 1.0, 6)] = np.asarray(val, dtype=np.float64)

    for phase, d in action.keys:
        for key, val in d.items():
            val = np.asarray(val, dtype=np.float64)
            if key.startswith("S:"):
                put("left_" + key[2:], phase, val)
                put("right_" + key[2:], phase, mirror_euler(val))
            elif key.startswith("L:"):
                put("left_" + key[2:], phase, val)
                put("right_" + key[2:], phase + 0.5, mirror_euler(val))
            else:
                put(key, phase, val)
    for key, val in STAND.items():      # unkeyed joints hold the standing pose
        side = key[2:]
        for j, v in (("left_" + side, np.asarray(val, float)),
                     ("right_" + side, mirror_euler(np.asarray(val, float)))):
            per.setdefault(j, {0.0: v})
    out = {}
    for j, d in per.items():
        ph = np.array(sorted(d))
        out[j] = (ph, np.stack([d[p] for p in ph]))
    return out
