"""Unusable bags give one clear error: missing, empty, not MCAP, truncated at any byte, corrupt,
or without the requested topic. `open_bag` reads only the summary, so some damage shows when the
data is read: each case here opens AND reads the bag. The CLIs exit non-zero with one line
naming the file and the problem, and leave no output file behind."""
from __future__ import annotations

import os
import random
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from mfpm_ros.bags.mcap_io import MCAP_MAGIC, BagError, BagWriter, open_bag
from mfpm_ros.bags.make_bag import make_bag

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("bags") / "small.mcap"
    make_bag(str(path), sequence="demo", seconds=1.0)
    return path


@pytest.fixture(scope="module")
def tiny_bag(tmp_path_factory) -> Path:
    """Two topics, three messages, every MCAP section (header, schemas, channels, a chunk,
    message indexes, summary, footer): small enough to cut at every single byte."""
    path = tmp_path_factory.mktemp("bags") / "tiny.mcap"
    with BagWriter(path) as writer:
        for t in (1, 2):
            writer.write("/a", {"data": [float(t)] * 4}, t, "std_msgs/msg/Float32MultiArray")
        writer.write("/b", {"data": "x"}, 3, "std_msgs/msg/String")
    return path


def record_boundaries(data: bytes) -> list[int]:
    """Offsets where an MCAP record starts (after the leading magic), and the end magic."""
    offsets, position = [], len(MCAP_MAGIC)
    while position + 9 <= len(data) - len(MCAP_MAGIC):
        offsets.append(position)
        (length,) = struct.unpack_from("<Q", data, position + 1)
        position += 9 + length
    offsets.append(position)
    return offsets


def _read_all(path: Path) -> int:
    return sum(1 for _ in open_bag(path).messages(decode=None))


def _expect_bag_error(path: Path, *words: str) -> str:
    with pytest.raises(BagError) as error:
        _read_all(path)
    text = str(error.value)
    assert text.startswith(str(path)), text
    assert any(word in text for word in words), text
    return text


def test_truncated_at_every_byte_is_refused(tiny_bag, tmp_path):
    data = tiny_bag.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data)
    for size in range(len(data) - 1, -1, -1):   # shorten one file in place: cheap
        os.truncate(cut, size)
        _expect_bag_error(cut, "truncated", "empty")


def test_truncated_at_record_boundaries_and_at_random(small_bag, tmp_path):
    data = small_bag.read_bytes()
    rng = random.Random(7)
    boundaries = record_boundaries(data)
    assert len(boundaries) > 10
    cuts = set(boundaries) | {b + 1 for b in boundaries} | {b - 1 for b in boundaries}
    cuts |= {rng.randrange(1, len(data)) for _ in range(50)} | {len(data) - 1, len(data) - 8}
    cut = tmp_path / "cut.mcap"
    for size in sorted(c for c in cuts if 0 < c < len(data)):
        cut.write_bytes(data[:size])
        _expect_bag_error(cut, "truncated")


def test_cut_with_the_end_marker_put_back_is_refused(small_bag, tmp_path):
    """A file that ends with the magic but lost bytes in between (e.g. a bad copy)."""
    data = small_bag.read_bytes()
    bad = tmp_path / "bad.mcap"
    for size in record_boundaries(data)[2:-1:5] + [len(data) // 2, len(data) - 20]:
        bad.write_bytes(data[:size] + MCAP_MAGIC)
        _expect_bag_error(bad, "truncated or corrupt", "corrupt")


def test_a_flipped_byte_in_the_data_is_refused(small_bag, tmp_path):
    data = bytearray(small_bag.read_bytes())
    # Inside the first chunk's compressed records (well past its fixed-size fields).
    chunk = record_boundaries(bytes(data))[1]
    data[chunk + 120] ^= 0xFF
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    # The summary is intact, so the file opens; reading the damaged chunk is refused.
    assert open_bag(bad).count("/keypoints") == open_bag(small_bag).count("/keypoints")
    _expect_bag_error(bad, "corrupt")
    with pytest.raises(BagError):
        open_bag(bad, full_check=True)


def test_a_corrupt_summary_is_refused_at_open(small_bag, tmp_path):
    data = bytearray(small_bag.read_bytes())
    (summary_start,) = struct.unpack_from("<Q", data, len(data) - 8 - 20)
    data[summary_start + 12] ^= 0x01          # inside the first summary record
    bad = tmp_path / "summary.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(BagError, match="summary section's CRC"):
        open_bag(bad)


def test_not_mcap_missing_empty_and_directory(tmp_path):
    noise = tmp_path / "noise.mcap"
    noise.write_bytes(random.Random(1).randbytes(10_000))
    _expect_bag_error(noise, "not an MCAP file")
    text = tmp_path / "text.mcap"
    text.write_text("hello, this is not a bag\n")
    _expect_bag_error(text, "not an MCAP file")
    _expect_bag_error(tmp_path / "missing.mcap", "no such MCAP file")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    _expect_bag_error(empty, "empty")
    _expect_bag_error(tmp_path, "directory")


# --------------------------------------------------------------------------- the CLIs


def _run(module: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True,
                          cwd=REPO, timeout=300)


def _bad_inputs(small_bag: Path, where: Path) -> dict[str, tuple[Path, str]]:
    data = small_bag.read_bytes()
    cases = {}
    # Cut just after the start marker, in the middle of the data, and one byte short.
    for name, size in (("cut_at_8", 8), ("cut_in_half", len(data) // 2),
                       ("cut_last_byte", len(data) - 1)):
        path = where / f"{name}.mcap"
        path.write_bytes(data[:size])
        cases[name] = (path, "truncated")
    noise = where / "noise.mcap"
    noise.write_bytes(random.Random(2).randbytes(4096))
    empty = where / "empty.mcap"
    empty.write_bytes(b"")
    cases.update({"random": (noise, "not an MCAP file"), "empty": (empty, "empty"),
                  "missing": (where / "missing.mcap", "no such MCAP file")})
    return cases


def _assert_one_clear_line(done: subprocess.CompletedProcess, tool: str, path: Path, word: str):
    assert done.returncode == 1, done.stderr
    assert "Traceback" not in done.stderr, done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith(f"{tool}: error:")]
    assert len(errors) == 1, done.stderr
    assert str(path) in errors[0] and word in errors[0], errors[0]


@pytest.mark.parametrize("case", ["cut_at_8", "cut_in_half", "cut_last_byte", "random", "empty",
                                  "missing"])
def test_replay_refuses_bad_bags_and_writes_nothing(small_bag, tmp_path, case):
    inputs = tmp_path / "in"
    inputs.mkdir()
    path, word = _bad_inputs(small_bag, inputs)[case]
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    done = _run("mfpm_ros.bags.replay", str(path), "-o", str(out_dir / "fit.mcap"))
    _assert_one_clear_line(done, "mfpm_replay", path, word)
    assert list(out_dir.iterdir()) == []          # no output, no temporary file


def test_replay_of_a_bag_corrupt_inside_writes_nothing(small_bag, tmp_path):
    """Damage that open_bag cannot see (a chunk's bytes) stops the replay when it is read."""
    data = bytearray(small_bag.read_bytes())
    data[record_boundaries(bytes(data))[1] + 120] ^= 0xFF
    bad = tmp_path / "in" / "flipped.mcap"
    bad.parent.mkdir()
    bad.write_bytes(bytes(data))
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    done = _run("mfpm_ros.bags.replay", str(bad), "-o", str(out_dir / "fit.mcap"))
    _assert_one_clear_line(done, "mfpm_replay", bad, "corrupt")
    assert list(out_dir.iterdir()) == []


def test_replay_names_the_topics_a_bag_has(small_bag, tmp_path):
    out = tmp_path / "fit.mcap"
    done = _run("mfpm_ros.bags.replay", str(small_bag), "-o", str(out), "--input-topic", "/detections")
    _assert_one_clear_line(done, "mfpm_replay", small_bag, "/detections")
    assert "/keypoints (std_msgs/msg/Float32MultiArray)" in done.stderr
    done = _run("mfpm_ros.bags.replay", str(small_bag), "-o", str(out), "--camera-info-topic", "/cam")
    _assert_one_clear_line(done, "mfpm_replay", small_bag, "/cam")
    done = _run("mfpm_ros.bags.replay", str(small_bag), "-o", str(out), "--input-type", "yolo")
    _assert_one_clear_line(done, "mfpm_replay", small_bag, "yolo_msgs/msg/DetectionArray")
    assert list(tmp_path.iterdir()) == []


def test_play_refuses_bad_bags(small_bag, tmp_path):
    for path, word in _bad_inputs(small_bag, tmp_path).values():
        done = _run("mfpm_ros.bags.play_record", "play", str(path))
        _assert_one_clear_line(done, "mfpm_play", path, word)
