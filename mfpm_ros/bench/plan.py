"""What the benchmark runs: how many clips per action, which camera views, which frames are scored."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mfpm_ros.bench.synth import ACTIONS, SETTINGS, make_sequence


# lifter_only: the learned initial pose, no optimisation; mfpm_init_torso: mfpm with its cold
# start from the torso instead of the lifter (the other methods start as --init says)
METHODS: tuple[str, ...] = ("lifter_only", "smplify", "mfpm_no_head", "mfpm_init_torso", "mfpm",
                            "mfpm_tracking")
COLD_METHODS: tuple[str, ...] = ("lifter_only", "smplify", "mfpm_no_head", "mfpm_init_torso", "mfpm")
RATE_HZ = 30.0          # the clips run at camera rate so the tracker sees real frame-to-frame motion
STRIDE = 3              # every 3rd frame is evaluated (10 Hz): cold fits dominate the run time
HEAD_POINTS25 = (0, 15, 16, 17, 18)   # BODY_25 nose, eyes, ears


@dataclass(frozen=True)
class BenchPlan:
    """How much data per action: ``clips`` clips of ``eval_per_clip`` evaluation frames."""
    clips: int
    eval_per_clip: int

    @property
    def frames(self) -> int:
        return self.clips * self.eval_per_clip


# Eight camera azimuths per action (front, back, both sides, then the four diagonals, each
# jittered): views matter more than frames, neighbouring frames of one clip are correlated.
FULL = BenchPlan(clips=8, eval_per_clip=8)        # 64 evaluation frames per action and setting
QUICK = BenchPlan(clips=4, eval_per_clip=2)       # 8 per action: front, back and both sides


def plan_for(frames: int | None, quick: bool) -> BenchPlan:
    base = QUICK if quick else FULL
    if frames is None:
        return base
    frames = max(1, int(frames))
    clips = min(base.clips if frames >= base.clips else frames, frames)
    return BenchPlan(clips=clips, eval_per_clip=int(math.ceil(frames / clips)))



@dataclass
class Clip:
    action: str
    setting: str
    view_deg: float
    seq: object                       # synth.SynthSequence
    eval_idx: list[int]               # frame indices scored


def make_clips(action: str, setting: str, plan: BenchPlan, seed: int, layout: str = "body25") -> list[Clip]:
    """Clips of one action: azimuths stratified over the circle so that front, side and back
    views all occur (flips happen side-on and from behind), each with its own seed."""
    rng = np.random.default_rng([seed, ACTIONS.index(action), SETTINGS.index(setting)])
    base = rng.uniform(0, 360)
    clips = []
    n_frames = (plan.eval_per_clip - 1) * STRIDE + 1
    for c in range(plan.clips):
        # Interleave the order front, back, side, other side so that 2 clips already cover
        # front and back.
        view = (base + (0, 180, 90, 270)[c % 4] + (c // 4) * 45 + rng.uniform(-20, 20)) % 360
        # proportions: consecutive cached bodies for consecutive clips, so every group meets
        # every view and action
        body = ACTIONS.index(action) * plan.clips + c if setting == "proportions" else None
        seq = make_sequence(action, people=1, seconds=n_frames / RATE_HZ, rate_hz=RATE_HZ,
                            layout=layout, seed=seed * 1000 + c, setting=setting, view_deg=view,
                            body=body)
        clips.append(Clip(action, setting, float(view), seq, list(range(0, n_frames, STRIDE))))
    return clips
