"""The CMU motion-capture corpus: where the clips are, whose they are, what they show, and the
one train/test split by subject that every learned part and the benchmark share.

Clips are files ``SS_TT.bvh`` (optionally ``.xz``/``.gz``/``.bz2``), SS = CMU subject, TT =
trial, in one folder: ``CMU_BVH_DIR`` or, by default, ``../shared/mocap/cmu`` next to the
repository (:func:`default_bvh_dir`). The files themselves never enter the repository.

Activity groups come from CMU's own motion index (the descriptions below are the index
entries of the clips the project's corpus holds; a clip not listed, from the full CMU
database or elsewhere, is described by a user-supplied index or falls into ``other``).

Split (:func:`split_of`): by subject, never by frame. Subjects 02 and 13 are the test subjects
of the corpus at hand, chosen so that every activity group has test clips (02: walk, run,
jump, punching and sword play, bending and washing; 13: sitting down, drinking, jumps,
boxing, steps and a ladder, laughing, exercise) and both BVH releases are in both halves
(02: MotionBuilder-friendly, 13: Daz-friendly). Subject 14 (the same activities as 13) stays in
training because it holds most of the corpus's sitting. Any other subject is assigned by a fixed hash
of its number (about one in five to test), so the split of the whole CMU database is
deterministic and the same for every tool.
"""
from __future__ import annotations

import os
import re
import zlib
from dataclasses import dataclass
from pathlib import Path

__all__ = ["ClipInfo", "GROUPS", "TEST_SUBJECTS", "TRAIN_SUBJECTS", "default_bvh_dir",
           "find_clips", "split_of", "train_test_clips", "activity_group", "DESCRIPTIONS"]

GROUPS: tuple[str, ...] = ("walk", "jump", "climb", "sit/stand", "sport", "everyday", "other")
TEST_SUBJECTS: tuple[int, ...] = (2, 13)
TRAIN_SUBJECTS: tuple[int, ...] = (1, 3, 5, 6, 7, 8, 9, 10, 11, 12, 14)
_CLIP_RE = re.compile(r"(\d{1,3})_(\d{1,3})\.bvh(\.xz|\.gz|\.bz2)?$")


@dataclass(frozen=True)
class ClipInfo:
    clip: str            # "SS_TT"
    subject: int
    trial: int
    path: Path
    description: str
    group: str
    split: str           # "train" | "test"


def _repo_root() -> Path:
    return Path(__file__).resolve().parents[2]


def default_bvh_dir() -> Path:
    """``$CMU_BVH_DIR``, else ``../shared/mocap/cmu`` relative to the repository root."""
    env = os.environ.get("CMU_BVH_DIR")
    return Path(env) if env else _repo_root().parent / "shared" / "mocap" / "cmu"


def split_of(subject: int) -> str:
    """'train' or 'test' for a CMU subject number (see module docstring)."""
    subject = int(subject)
    if subject in TEST_SUBJECTS:
        return "test"
    if subject in TRAIN_SUBJECTS:
        return "train"
    return "test" if zlib.crc32(f"cmu-subject-{subject}".encode()) % 5 == 0 else "train"


# (pattern, group), first match wins: exercise before "jump", climbing before "jump down"
_GROUP_RULES: tuple[tuple[str, str], ...] = (
    (r"jumping jacks|squat|stretch|tai chi|dance|laugh", "other"),
    (r"climb|ladder|\bsteps\b", "climb"),
    (r"\bsit\b|stand up|stool", "sit/stand"),
    (r"soccer|basketball|box|punch|sword|kick|throw", "sport"),
    (r"jump", "jump"),
    (r"walk|run|jog|march|stride|navigate", "walk"),
    (r"drink|bottle|wash|sweep|mop|bend|scoop|reach|lift|traffic|wave|point", "everyday"),
)


def activity_group(description: str) -> str:
    """One of :data:`GROUPS` for a CMU index description (keyword rules, first match)."""
    text = description.lower()
    for pattern, group in _GROUP_RULES:
        if re.search(pattern, text):
            return group
    return "other"


def find_clips(bvh_dir: str | os.PathLike | None = None,
               descriptions: dict[str, str] | None = None) -> list[ClipInfo]:
    """Every ``SS_TT.bvh[.xz|.gz|.bz2]`` in ``bvh_dir`` (default :func:`default_bvh_dir`),
    sorted by subject and trial. ``descriptions``: clip -> index text for clips the built-in
    index lacks. Raises FileNotFoundError naming the folder if it has no clips."""
    folder = Path(bvh_dir) if bvh_dir is not None else default_bvh_dir()
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder (set CMU_BVH_DIR to the folder of "
                                "the CMU BVH files)")
    index = {**DESCRIPTIONS, **(descriptions or {})}
    found: dict[str, ClipInfo] = {}
    for path in sorted(folder.iterdir()):
        m = _CLIP_RE.fullmatch(path.name)
        if not m:
            continue
        subject, trial = int(m.group(1)), int(m.group(2))
        clip = f"{subject:02d}_{trial:02d}"
        if clip in found:          # the same trial both plain and compressed: take the first
            continue
        text = index.get(clip, "unknown")
        found[clip] = ClipInfo(clip, subject, trial, path, text, activity_group(text),
                               split_of(subject))
    if not found:
        raise FileNotFoundError(f"{folder}: no SS_TT.bvh[.xz] clips")
    return sorted(found.values(), key=lambda c: (c.subject, c.trial))


def train_test_clips(bvh_dir=None) -> tuple[list[ClipInfo], list[ClipInfo]]:
    """(train clips, test clips) of the corpus in ``bvh_dir``, split by subject."""
    clips = find_clips(bvh_dir)
    return [c for c in clips if c.split == "train"], [c for c in clips if c.split == "test"]


# CMU's motion index (mocap.cs.cmu.edu, as compiled by B. Hahne for cgspeed.com), the entries of
# the clips in the project's corpus.
_INDEX = """
01_01 playground - forward jumps, turn around
01_02 playground - climb
01_03 playground - climb, hang, swing
01_04 playground - climb
01_05 playground - climb, go under
01_06 playground - climb, sit, dangle legs, descend
01_07 playground - climb, sit, dangle legs, jump down
01_08 playground - climb, sit, dangle legs, rock back, lower self to ground
01_09 playground - climb, hang, hold self up with arms straight, swing, drop, sit, dangle legs, go under
01_10 playground - climb, swing, lean back, drop
01_11 playground - climb, hang, lean over, jump down
01_12 playground - climb, pull up, dangle, sit, lower self to ground
01_13 playground - climb, go under, jump down
01_14 playground - climb, jump down, dangle, legs push off against
02_01 walk
02_02 walk
02_03 run/jog
02_04 jump, balance
02_05 punch/strike
02_06 bend over, scoop up, rise, lift arm
02_07 swordplay
02_08 swordplay
02_09 swordplay
02_10 wash self
03_01 walk on uneven terrain
03_02 walk on uneven terrain
03_03 walk on uneven terrain
03_04 walk on uneven terrain
05_01 walk
05_02 dance - expressive arms, pirouette
05_03 dance - sideways arabesque, turn step, folding arms
05_04 dance - sideways arabesque, folding arms, bending back
05_05 dance - quasi-cou-de-pied, raised leg above hip-height, jete en tourant
05_06 dance - cartwheel-like start, pirouettes, jete
05_07 dance - small jetes, attitude/arabesque, shifted-axis pirouette, turn
05_08 dance - rond de jambe in the air, jete, turn
05_09 dance - glissade devant, glissade derriere, attitude/arabesque
05_10 dance - glissade devant, glissade derriere, attitude/arabesque
05_11 dance - sideways steps, pirouette
05_12 dance - arms held high, pointe tendue a terre, upper body rotation
05_13 dance - small jetes, pirouette
05_14 dance - retire derriere, attitude/arabesque
05_15 dance - retire derriere, attitude/arabesque
05_16 dance - coupe dessous, jete en tourant
05_17 dance - coupe dessous, grand jete en tourant
05_18 dance - attitude/arabesque, jete en tourant, bending back
05_19 dance - attitude/arabesque, jete en tourant, bending back
05_20 dance - attitude/arabesque, jete en tourant, bending back
06_01 walk
06_02 basketball - forward dribble
06_03 basketball - forward dribble
06_04 basketball - forward dribble
06_05 basketball - forward dribble
06_06 basketball - backward dribble
06_07 basketball - backward dribble
06_08 basketball - sideways dribble
06_09 basketball - sideways dribble
06_10 basketball - forward dribble, 90-degree left turns
06_11 basketball - forward dribble, 90-degree right turns
06_12 basketball - forward dribble, 90-degree right turns, crossover dribble
06_13 basketball - low, fast free style dribble, dribble through legs
06_14 basketball - crossover dribble, shoot
06_15 basketball - dribble, shoot
07_01 walk
07_02 walk
07_03 walk
07_04 slow walk
07_05 slow walk
07_06 walk
07_07 walk
07_08 walk
07_09 walk
07_10 walk
07_11 walk
07_12 brisk walk
08_01 walk
08_02 walk
08_03 walk
08_04 slow walk
08_05 walk/stride
08_06 walk
08_07 walk, exaggerated stride
08_08 walk
08_09 walk
08_10 walk
08_11 slow walk/stride
09_01 run
09_02 run
09_03 run
09_04 run
09_05 run
09_06 run
09_07 run
09_08 run
09_09 run
09_10 run
09_11 run
09_12 navigate - walk forward, backward, sideways
10_01 soccer - kick ball
10_02 soccer - kick ball
10_03 soccer - kick ball
10_04 walk
10_05 soccer - kick ball
10_06 soccer - kick ball
11_01 soccer - kick ball
12_01 walk
12_02 walk
12_03 walk
12_04 tai chi
13_01 sit on high stool, stand up
13_02 sit on high stool, stand up
13_03 sit on high stool, stand up
13_04 sit on stepstool, chin in hand
13_05 sit on stepstool, hands against chin, fidget, stand up
13_06 sit on stepstool, hands against chin, elbow out, stand up
13_07 unscrew bottlecap, drink soda
13_08 unscrew bottlecap, drink soda, screw on bottlecap
13_09 drink soda
13_10 jump up to grab, reach for, tiptoe
13_11 forward jump
13_12 jump up to grab, reach for, tiptoe
13_13 forward jump
13_14 laugh
13_15 laugh
13_16 laugh
13_17 boxing
13_18 boxing
13_19 forward jump
13_20 wash windows
13_21 wash windows
13_22 wash windows
13_23 sweep floor
13_24 sweep floor
13_25 sweep floor
13_26 direct traffic, wave
13_27 direct traffic, wave, point
13_28 direct traffic, wave, point
13_29 jumping jacks, side twists, bend over, squats
13_30 jumping jacks, side twists, squats, jog
13_31 jumping jacks, side twists, bend over, jog
13_32 forward jump
13_33 climb ladder
13_34 climb ladder
13_35 climb 3 steps
13_36 climb 3 steps
13_37 climb 3 steps
13_38 climb 3 steps
13_39 jump
13_40 jump
13_41 jump
13_42 jump
14_01 boxing
14_02 boxing
14_03 boxing
14_04 drink soda, screw on bottlecap
14_05 unscrew bottlecap, drink soda
14_06 jumping jacks, jog, squats, side twists, stretches
14_07 jump up to grab, reach for, tiptoe
14_08 jump up to grab, reach for, tiptoe
14_09 jump up to grab, reach for, tiptoe
14_10 wash windows
14_11 wash windows
14_12 wash windows
14_13 mop floor
14_14 jumping jacks, jog, squats, side twists, stretches
14_15 mop floor
14_16 sweep floor
14_17 laugh
14_18 laugh
14_19 laugh
14_20 jumping jacks, side twists, reach up, bend over
14_21 climb 3 steps
14_22 climb 3 steps
14_23 climb 3 steps
14_24 direct traffic, wave, point
14_25 direct traffic, wave, point
14_26 direct traffic, wave, point
14_27 sit on high stool, stand up
14_28 sit on high stool, stand up
14_29 sit on stepstool, stand up, swing legs
14_30 sit on stepstool, ankle on other knee, hand on chin
14_31 sit on stepstool, stand up
14_32 sit on stepstool, stand up
14_33 climb ladder
14_34 climb ladder
14_35 climb ladder
14_36 sit on stepstool, stand up
14_37 drink soda
"""
DESCRIPTIONS: dict[str, str] = {line[:5]: line[6:].strip()
                                for line in _INDEX.strip().splitlines()}
