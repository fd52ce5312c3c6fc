"""The BVH reader on real CMU clips of both cgspeed releases, and on damaged copies."""
from __future__ import annotations

import lzma

import numpy as np
import pytest

from mfpm_ros.mocap.bvh import BVHError, parse_bvh, read_bvh
from mfpm_ros.mocap.skeletons import RELEASES, release_for
from shared_data import shared_path

CORPUS = shared_path("cmu")
pytestmark = pytest.mark.shared_data("cmu/02_01.bvh.xz", "cmu/14_04.bvh.xz")


def _bone(clip, a: str, b: str, frame: int, scale: float) -> float:
    pos, _ = clip.forward_kinematics([frame], scale=scale)
    i, j = clip.skeleton.index[a], clip.skeleton.index[b]
    return float(np.linalg.norm(pos[0, i] - pos[0, j]))


def test_motionbuilder_release_clip():
    clip = read_bvh(CORPUS / "02_01.bvh.xz")
    release = release_for(clip.skeleton)
    assert release is RELEASES["cmu-mb"]
    assert clip.num_frames == 344
    assert len(clip.skeleton.joint_names) == 31
    assert clip.fps == pytest.approx(120.0, rel=1e-4)
    # the shin of this subject: OFFSET 2.49236 -6.84770 0 (1/0.45 inch units) = 0.4113 m,
    # the same in every frame (forward kinematics keeps bone lengths)
    for frame in (0, 100, 343):
        assert _bone(clip, "LeftLeg", "LeftFoot", frame, release.metres_per_unit) == \
            pytest.approx(0.4113, abs=5e-4)
    pos, rot = clip.forward_kinematics(scale=release.metres_per_unit)
    assert pos.shape == (344, len(clip.skeleton.names), 3)
    assert np.allclose(np.einsum("fjki,fjkl->fjil", rot, rot), np.eye(3), atol=1e-9)


def test_daz_release_clip():
    clip = read_bvh(CORPUS / "14_04.bvh.xz")
    release = release_for(clip.skeleton)
    assert release is RELEASES["cmu-daz"]
    assert clip.num_frames == 760
    assert len(clip.skeleton.joint_names) == 43
    # the Aiko3 rig's thigh (lThigh -> lShin) 36.8 cm and shin (lShin -> lFoot) 45.4 cm
    assert _bone(clip, "lThigh", "lShin", 500, 0.01) == pytest.approx(0.368, abs=1e-3)
    assert _bone(clip, "lShin", "lFoot", 500, 0.01) == pytest.approx(0.454, abs=1e-3)
    # frame 0 is the added T-pose: standing, toes on the ground, about 1.5 m tall
    pos, _ = clip.forward_kinematics([0], scale=0.01)
    assert 1.4 < pos[0, :, 1].max() - pos[0, :, 1].min() < 1.6


def _text(name: str) -> str:
    return lzma.decompress((CORPUS / name).read_bytes()).decode("ascii")


def test_truncated_file_names_file_and_line(tmp_path):
    lines = _text("02_01.bvh.xz").splitlines(keepends=True)
    path = tmp_path / "cut.bvh"
    path.write_text("".join(lines[:300]))              # 300 of 530 lines: motion cut short
    with pytest.raises(BVHError, match=r"cut\.bvh: line 300: motion ends after 113 of 344 "
                                       r"frames \(truncated file\?\)"):
        read_bvh(path)
    path.write_text("".join(lines[:250]) + lines[250][:40])   # cut inside a line
    with pytest.raises(BVHError, match=r"cut\.bvh: line 251: expected 96 values, found \d+ \(truncated file\?\)"):
        read_bvh(path)
    path.write_text("".join(lines[:120]))               # cut inside the hierarchy
    with pytest.raises(BVHError, match=r"cut\.bvh: line 120: file ends inside the header"):
        read_bvh(path)
    compressed = (CORPUS / "02_01.bvh.xz").read_bytes()
    xz = tmp_path / "cut.bvh.xz"
    xz.write_bytes(compressed[: len(compressed) // 2])
    with pytest.raises(BVHError, match=r"cut\.bvh\.xz: cannot decompress"):
        read_bvh(xz)


def test_garbled_file_names_file_and_line(tmp_path):
    lines = _text("14_04.bvh.xz").splitlines(keepends=True)
    motion = next(i for i, ln in enumerate(lines) if ln.startswith("Frame Time")) + 1
    bad = list(lines)
    values = bad[motion + 10].split()
    values[7] = "1.5e"                                  # not a number
    bad[motion + 10] = " ".join(values) + "\n"
    with pytest.raises(BVHError, match=rf"line {motion + 11}: not a number: '1.5e'"):
        parse_bvh("".join(bad), "garbled.bvh")
    bad = list(lines)
    bad[8] = bad[8].replace("Zrotation", "Qrotation")  # line 9: CHANNELS of abdomen
    with pytest.raises(BVHError, match=r"garbled\.bvh: line 9: unknown channel 'Qrotation'"):
        parse_bvh("".join(bad), "garbled.bvh")
    bad = list(lines)
    bad[2] = "\n"                                      # the root's '{'
    with pytest.raises(BVHError, match=r"garbled\.bvh: line 4: expected '\{' after ROOT hip"):
        parse_bvh("".join(bad), "garbled.bvh")
    path = tmp_path / "binary.bvh"
    path.write_bytes(b"HIERARCHY\nROOT \xff\xfe\n")
    with pytest.raises(BVHError, match=r"binary\.bvh: line 2: not a text file"):
        read_bvh(path)


def test_unknown_rig_is_not_guessed():
    text = ("HIERARCHY\nROOT pelvis\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition "
            "Zposition\n End Site\n {\n  OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 2\n"
            "Frame Time: 0.5\n0 0 0\n1 2 3\n")
    clip = parse_bvh(text, "tiny.bvh")
    assert clip.num_frames == 2 and clip.skeleton.names == ("pelvis", "pelvis_End")
    assert release_for(clip.skeleton) is None
    pos, _ = clip.forward_kinematics(scale=0.5)
    assert np.allclose(pos[1], [[0.5, 1.0, 1.5], [0.5, 1.5, 1.5]])
