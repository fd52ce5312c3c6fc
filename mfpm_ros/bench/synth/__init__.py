"""Synthetic keypoint sequences with ground truth: the one generator behind the benchmark
(``mfpm_bench``) and the bag writer (``mfpm_make_bag``).

Nothing here needs a dataset: bodies come from the SMPL-format body model (the shipped open
model by default), motions from keyframes written here, detections from a pinhole projection
plus detector-like corruption. Everything is deterministic for a seed.

API (exact; what the bag writer uses)
-------------------------------------
``make_sequence(name, *, people=1, seconds=None, rate_hz=30.0, layout="body25", seed=0,
setting="same-model", view_deg=None, start_ns=0, config=None, model=None) -> SynthSequence``

* ``name``: one of ``SEQUENCES``: the paper's 11 actions ``ACTIONS`` (``"Forward"``,
  ``"Rolling"``, ``"Chatting"``, ``"Sitting"``, ``"Walking"``, ``"Working"``, ``"Boxing"``,
  ``"Batting"``, ``"Crouch"``, ``"Turn right"``, ``"Running"``; case-insensitive, ``_``/``-`` for
  spaces also accepted, e.g. ``"turn_right"``) or ``"demo"`` (person 1 walks and turns around a
  loop for the whole sequence; person 2 starts walking in from outside the right image border at
  4 s (in view, truncated, from about 4.8 s), stops beside the loop and stands chatting; further
  people enter 2 s apart), or ``"leave"`` (the demo's scene, 2.5 s by default, with person 2
  standing beside the loop from the start and walking out of the right image border from
  0.5 s: out of view from about 2 s). For an action, ``people`` > 1 puts several
  people side by side, each with its own shape, phase, heading and head motion.
* ``seconds``: default ``DEFAULT_SECONDS[name]`` (10 s for ``demo``); ``rate_hz`` frames/s.
* ``layout``: ``"body25" | "coco17" | "coco18"`` (the keypoint order is
  ``mfpm_ros.model.keypoints.LAYOUTS[layout]``).
* ``setting``: ``"same-model"`` (ground-truth bodies are the fitter's own model with betas,
  pose and the model's keypoint regressor; the fitter is told the true camera) or ``"mismatch"``
  (bodies the model cannot represent: per-person bone-length changes and a smooth per-vertex
  displacement outside its 10 shape components, every keypoint offset by a few cm from where the
  model's regressor puts it, and ``fit_camera`` with a focal length off by up to
  +-``MismatchConfig.focal_error``).
* ``view_deg``: camera azimuth measured from person 1's initial facing direction (0 = camera in
  front, 90 = the person's left side, 180 = behind); ``None`` draws one at random.
* ``start_ns``: stamp of frame 0 (frame i is at ``start_ns + round(i * 1e9 / rate_hz)``).
* ``config``: ``SynthConfig`` (scene, corruption, mismatch settings); ``model``: a loaded
  ``BodyModel`` (default: the open model, loaded once and cached, float64).

``SynthSequence`` fields: ``name, setting, layout, rate_hz, seed``, ``camera`` (true
intrinsics, a ``mfpm_ros.geometry.Camera``; 1280 x 720, f = 900 px by default; points at or
behind the camera are missing keypoints), ``fit_camera`` (the intrinsics to
give the fitter / publish as ``CameraInfo``; equal to ``camera`` in same-model), ``people``
(list of ``PersonInfo(track_id, betas (10,), enter_s, action)``), ``frames`` (list of
``SynthFrame``), ``faces`` (F,3) and ``vertices(i) -> list[(V,3)]`` (the true meshes of frame i,
camera frame, same order as that frame's people; computed on demand), ``camera_rotation`` (3,3)
and ``camera_centre`` (3,): the world (y up, ground at y = 0) -> camera rotation and the camera's
position, with ``camera_height_m`` and ``camera_pitch_rad`` (below the horizon) derived from them.

``SynthFrame`` per frame (P = the people visible in that frame, in track order):

* ``index: int``, ``stamp_ns: int``, ``track_ids: list[str]`` (P,) e.g. ``["1", "2"]``
* ``keypoints (P,K,3) float64``: detections in ``layout``: x px, y px, confidence in [0, 1]
  (0 with x = y = 0 = missing, as OpenPose writes it)
* ``keypoints_clean (P,K,3)``: exact projections of the true keypoints, confidence 1 (0 when
  behind the camera); no noise, drops, swaps or truncation
* ``joints3d (P,25,3) float64``: true BODY_25 keypoints in metres, camera optical frame (x right,
  y down, z forward) -- the 3D points whose projections the detector saw
* ``smpl (P,85) float64``: ``betas(10) global_orient(3) body_pose(69) transl(3)`` in the camera
  optical frame (axis-angle, SMPL order). In ``mismatch`` these are the parameters of the body
  before its perturbation, so they do not reproduce ``joints3d`` exactly (that is the point).
* ``head_forward (P,3)``: unit vector the face points at (the head joint's rotation applied to
  the model's +z), camera frame.

A person is left out of a frame when fewer than ``SceneConfig.min_visible`` keypoints are
inside the image (walking in from outside the frame).

Motions
-------
Each action is a set of keyframes over the SMPL joints, in anatomical Euler angles per joint
(degrees, ``R = Rx(a) @ Ry(b) @ Rz(c)`` in the parent's frame; SMPL's rest frames are aligned
with the body: x = body's left, y = up, z = forward), interpolated with a Catmull-Rom spline
(C1-smooth; cyclic actions wrap), then per person: a tempo and amplitude scale, a constant
per-joint offset, a slow random wobble, and head turns (yaw/pitch of neck + head) that are
independent of the torso. Every angle is then clipped to ``JOINT_RANGES_DEG`` (normal active
ranges of motion, see there) and converted to axis-angle. The feet are put on the ground plane
every frame. Locomotion: walking and running go round a circle (so every viewpoint occurs),
Turn right turns on the spot, Forward steps forward and back. Interpretations (the paper gives
only the names; MPI-INF-3DHP's clips are not available): Forward = step and reach forward,
Rolling = arm circles with a rolling torso, Working = bent over a workbench, Batting = a
baseball swing, Crouch = squat down and up.

Detector corruption (``CorruptionConfig``)
------------------------------------------
Per keypoint: a difficulty d ~ Beta(2, 5); Gaussian noise with sd ``noise_px * H / 1000 *
(0.6 + 1.6 d)`` (5 px at 1000 px image height by default); confidence ``0.95 - 0.6 d`` (+-0.03)
so low confidence goes with large error; 1 % outliers (a 20-60 px jump, confidence <= 0.6); 3 %
random misses. Self-occlusion: face points on the far side of the head (eyes and nose once the
face turns > ~100 deg away, an ear once the head is turned past it) and limb points behind the
torso's 2D outline are missed with probability 0.6, else reported with 0.4 x confidence and
2 x noise. Per person-frame, 2 % left/right swaps of one limb group (arms, legs with feet, or
eyes + ears). Points outside the image (or behind the camera) are missing.

Not modelled: image evidence of any kind, detector errors correlated over time or between
joints beyond the swaps, systematic detector biases other than the mismatch offsets, people
occluding each other or objects occluding people, lens distortion, motion blur, clothing, and
real motion-capture statistics (the motions are eleven keyframed templates with random
variation).
"""
from .actions import (ACTION_SPECS, ACTIONS, DEFAULT_SECONDS, SEQUENCES, SETTINGS, Action,
                      action_slug, canonical_name)
from .config import CorruptionConfig, MismatchConfig, SceneConfig, SynthConfig
from .corruption import corrupt
from .motion import JOINT_RANGES_DEG, action_pose, catmull_rom, joint_range
from .sequence import PersonInfo, SynthFrame, SynthSequence, make_sequence

__all__ = ["ACTION_SPECS", "ACTIONS", "DEFAULT_SECONDS", "SEQUENCES", "SETTINGS", "Action",
           "action_slug", "canonical_name", "CorruptionConfig", "MismatchConfig",
           "SceneConfig", "SynthConfig", "corrupt", "JOINT_RANGES_DEG", "action_pose", "catmull_rom",
           "joint_range", "PersonInfo", "SynthFrame", "SynthSequence", "make_sequence"]
