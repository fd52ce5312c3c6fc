"""Where the tests find public data that is not part of the project (``../shared`` beside the
repository, as CI has it), and the one marker for tests that need it.

    @pytest.mark.shared_data("real/lsp_im1010_openpose.json")
    def test_x():
        path = shared_path("real/lsp_im1010_openpose.json")

A marked test whose data is missing is reported as not run, with the reason, on a clone without
``../shared``; in CI (``CI`` set) the same is a failure. Paths under ``cmu/`` resolve to the CMU
motion-capture folder, ``CMU_BVH_DIR`` when set.
"""
from __future__ import annotations

import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MARKER = "shared_data"


def shared_dir() -> Path:
    return Path(os.environ.get("MFPM_SHARED_DIR") or ROOT.parent / "shared")


def cmu_dir() -> Path:
    return Path(os.environ.get("CMU_BVH_DIR") or shared_dir() / "mocap" / "cmu")


def shared_path(relative: str = "") -> Path:
    """``relative`` under ``../shared`` (``cmu/...`` under the CMU folder)."""
    if relative == "cmu" or relative.startswith("cmu/"):
        return cmu_dir() / relative[4:]
    return shared_dir() / relative


def in_ci() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


def missing(paths: tuple[str, ...]) -> list[Path]:
    """The marker's paths (or ``../shared`` itself when it names none) that do not exist."""
    wanted = [shared_path(p) for p in paths] or [shared_dir()]
    return [p for p in wanted if not p.exists()]
