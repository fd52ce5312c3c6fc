"""Configuration of the synthetic sequences: scene, detector corruption, model mismatch."""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class SceneConfig:
    width: int = 1280                       # a common 720p camera
    height: int = 720
    focal_px: float = 900.0                 # ~71 deg horizontal field of view at 1280 px
    distance_m: tuple[float, float] = (3.5, 6.0)     # camera to the action's centre
    camera_height_m: tuple[float, float] = (0.9, 2.0)  # tripod to ceiling-ish mount
    person_spacing_m: float = 1.4           # side by side when people > 1
    min_visible: int = 4                    # fewer keypoints in the image = not detected


@dataclass(frozen=True)
class CorruptionConfig:
    enabled: bool = True                    # False: keypoints == keypoints_clean (in image)
    noise_px: float = 5.0                   # Gaussian sigma per coordinate at 1000 px height
    drop_prob: float = 0.03                 # random misses (confidence 0)
    outlier_prob: float = 0.01              # detector jumps to a wrong spot
    outlier_px: tuple[float, float] = (20.0, 60.0)   # size of a jump at 1000 px height
    swap_prob: float = 0.02                 # per person-frame: one limb pair's left/right swapped
    occlusion: bool = True                  # self-occlusion (torso, back of the head)
    occluded_drop_prob: float = 0.6         # an occluded point is missed, else low confidence


@dataclass(frozen=True)
class MismatchConfig:
    bone_scale_sd: float = 0.04             # per-segment length factor N(1, sd), clipped +-10 %
    vertex_offset_m: float = 0.008          # amplitude of a smooth per-vertex displacement
    keypoint_offset_m: float = 0.015        # sd of each keypoint's offset (per axis, joint frame)
    head_offset_m: float = 0.006            # the same for nose, eyes, ears (smaller head)
    focal_error: float = 0.15               # fit_camera focal = true * U(1 - e, 1 + e)


@dataclass(frozen=True)
class SynthConfig:
    scene: SceneConfig = field(default_factory=SceneConfig)
    corruption: CorruptionConfig = field(default_factory=CorruptionConfig)
    mismatch: MismatchConfig = field(default_factory=MismatchConfig)
    head_yaw_deg: float = 50.0              # amplitude of the independent head turns
    head_pitch_deg: float = 15.0
    # random adults: the model population's adult bands (SMPL: N(0, 1)), z ~ N(0, sd), clipped
    shape_sd: float = 1.0
    shape_clip: float = 2.5

