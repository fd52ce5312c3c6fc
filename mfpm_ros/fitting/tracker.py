"""Tracker: each person's last fit, warm starts, expiry and resets on time jumps.

``Tracker(fitter, TrackerConfig()).step(stamp_ns, keypoints (P,K,3), layout, camera,
track_ids=None, with_vertices=False) -> list[FitResult]`` (one per input person, in order, with
``track_id`` set for fitted people).

* Association: by the input's track ids when given (strings; a numeric id keeps its number as
  ``track_id``), otherwise by nearest 2D keypoints: the mean distance over the keypoints both
  the detection and the track's last detection have, divided by the track's 2D torso height;
  pairs are matched by the Hungarian method and kept below
  ``TrackerConfig.association_max_rel_dist``.
* A matched person is fitted warm from the track's last fit moved on at its last velocity
  (``Fitter.fit(init=...)``: the final stage only, few iterations, temporal smoothness). It is
  fitted cold as well when the warm fit is lost, when it was doubtful on this frame and the one
  before, and every ``TrackerConfig.cold_check_every`` frames (``Fitter.fit(cold=...)``); the
  cold fit replaces it only when clearly better (always when the warm fit failed outright).
  New people are fitted cold.
* Tracks not seen for ``max_age_s`` expire. A stamp earlier than the previous one (a bag loop,
  a simulator reset) or later by more than ``max_stamp_jump_s`` resets all tracks, and so does
  a change of layout.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from mfpm_ros.model.keypoints import LAYOUTS, TORSO_POINTS
from mfpm_ros.geometry import Camera
from .config import TrackerConfig
from .fitter import FitResult, Fitter, doubtful


@dataclass
class _Track:
    track_id: int
    result: FitResult
    keypoints: np.ndarray      # (K,3) the detection it was last fitted to
    stamp_ns: int
    previous: FitResult | None = None    # the fit before, for the velocity
    previous_stamp_ns: int = 0
    since_cold: int = 0                  # frames since the last cold fit of this person
    reference: float = 0.0               # its usual joint energy per keypoint (running mean)
    doubtful: bool = False               # its last warm fit was doubtful


#: a joint's axis-angle change between two fits above which it is taken for a wrap of the
#: representation (|theta| passing pi turns the vector round, as a cold refit may), not for
#: motion: on the benchmark's running at 30 Hz a warm fit's largest joint turn is about 0.2 rad
MAX_ROTVEC_STEP = 1.0


def predicted(tracks: list[_Track], stamp_ns: int, gain: float) -> list[FitResult]:
    """Each track's last fit moved on to ``stamp_ns`` at its last velocity times ``gain``:
    every parameter linearly, ``last + a (last - previous)`` with ``a = gain * dt / dt_last``
    (at most 2: a long gap is not extrapolated further), the joint rotations in their
    axis-angle parameters too. For the small change of one frame that is the rotation
    ``R_last (R_prev^T R_last)^a`` to first order, at a tenth of the cost (scipy's rotations
    took 0.6 ms of a 10 ms warm fit); a joint whose axis-angle wrapped between the two fits
    (a change above ``MAX_ROTVEC_STEP``) keeps its last rotation. Shape is kept. The last fit
    itself when there is no velocity yet."""
    out = []
    for track in tracks:
        last, before = track.result, track.previous
        dt_last = track.stamp_ns - track.previous_stamp_ns
        moved = {}
        if before is not None and gain > 0 and dt_last > 0:
            a = gain * min(max((stamp_ns - track.stamp_ns) / dt_last, 0.0), 2.0)
            now = np.concatenate([last.global_orient, last.body_pose]).reshape(24, 3)
            step = now - np.concatenate([before.global_orient, before.body_pose]).reshape(24, 3)
            step[np.einsum("ij,ij->i", step, step) > MAX_ROTVEC_STEP ** 2] = 0.0
            pose = (now + a * step).reshape(-1)
            moved = {"global_orient": pose[:3], "body_pose": pose[3:],
                     "transl": last.transl + a * (last.transl - before.transl)}
        energy = {**last.energy, "reference_per_point": track.reference}
        out.append(dataclasses.replace(last, **moved, energy=energy))
    return out


class Tracker:
    def __init__(self, fitter: Fitter, config: TrackerConfig | None = None) -> None:
        self.fitter = fitter
        self.config = config if config is not None else TrackerConfig()
        self.tracks: dict[int, _Track] = {}
        self._last_stamp_ns: int | None = None
        self._layout: str | None = None
        self._next_id = 0
        self._external: dict[str, int] = {}
        self.resets = 0              # how many times a time jump or layout change reset tracks

    def reset(self) -> None:
        """Forget all tracks (the next frame is fitted cold)."""
        self.tracks.clear()
        self._external.clear()
        self._last_stamp_ns = None

    # --- ids -----------------------------------------------------------------------------------

    def _new_id(self) -> int:
        while self._next_id in self.tracks or self._next_id in self._external.values():
            self._next_id += 1
        self._next_id += 1
        return self._next_id - 1

    def _external_id(self, key: str) -> int:
        """The int track id of an input track id string: its number when it is one (and not
        taken by another string), else a fresh id; stable for the tracker's lifetime."""
        key = str(key)
        if key not in self._external:
            try:
                number = int(key)
            except ValueError:
                number = None
            if number is None or number < 0 or number in self._external.values():
                number = self._new_id()
            self._external[key] = number
        return self._external[key]

    # --- association ---------------------------------------------------------------------------

    def _torso_height(self, keypoints: np.ndarray, layout: str) -> float:
        """2D torso height (px) of one detection (K,3), else a third of its extent, >= 1."""
        names = LAYOUTS[layout]
        idx = [names.index(n) for n in TORSO_POINTS]
        pts = keypoints[idx]
        ok = (pts[:, 2] > 0) & np.isfinite(pts).all(1)
        if ok[:2].any() and ok[2:].any():
            sh = pts[:2][ok[:2], :2].mean(0)
            hip = pts[2:][ok[2:], :2].mean(0)
            h = float(np.linalg.norm(sh - hip))
            if np.isfinite(h) and h > 1.0:
                return h
        good = keypoints[(keypoints[:, 2] > 0) & np.isfinite(keypoints).all(1), :2]
        if len(good) >= 2:
            return max(float(np.linalg.norm(good.max(0) - good.min(0))) / 3.0, 1.0)
        return 1.0

    def _match_by_keypoints(self, keypoints: np.ndarray, layout: str) -> list[int | None]:
        """Hungarian matching of detections (P,K,3) to tracks on the mean 2D distance over the
        points both have, relative to the track's 2D torso height; a pair sharing fewer than 3
        points cannot match."""
        people = keypoints.shape[0]
        tracks = list(self.tracks.values())
        out: list[int | None] = [None] * people
        if not tracks or people == 0:
            return out
        last = np.stack([track.keypoints for track in tracks])                    # (T,K,3)
        visible_now = (keypoints[:, :, 2] > 0) & np.isfinite(keypoints).all(-1)   # (P,K)
        visible_then = (last[:, :, 2] > 0) & np.isfinite(last).all(-1)            # (T,K)
        both = visible_now[:, None] & visible_then[None]                         # (P,T,K)
        with np.errstate(invalid="ignore"):
            distance = np.linalg.norm(keypoints[:, None, :, :2] - last[None, :, :, :2], axis=-1)
        shared = both.sum(-1)
        mean = np.where(both, distance, 0.0).sum(-1) / np.maximum(shared, 1)
        heights = np.array([self._torso_height(track.keypoints, layout) for track in tracks])
        cost = np.where(shared >= 3, mean / heights[None], np.inf)                # (P,T)
        finite = np.where(np.isfinite(cost), cost, 1e9)
        from scipy.optimize import linear_sum_assignment
        rows, cols = linear_sum_assignment(finite)
        for p, t in zip(rows, cols):
            if cost[p, t] < self.config.association_max_rel_dist:
                out[p] = tracks[t].track_id
        return out

    # --- cold fits of tracked people -----------------------------------------------------------

    def _cold_check(self, track: _Track) -> bool | None:
        """Fitter.fit's ``cold`` for a tracked person: True when its periodic check is due,
        None (the fitter's doubt test) after a doubtful frame, else False."""
        if track.since_cold >= self.config.cold_check_every:
            return True
        return None if track.doubtful else False

    def _remember(self, tid: int, result: FitResult, keypoints: np.ndarray, stamp_ns: int) -> None:
        """Keep a fitted person's track: its fit, the one before (for the velocity), when it
        was last fitted cold, its usual energy level and whether this fit was doubtful."""
        before = self.tracks.get(tid)
        per_point = result.energy.get("joints_per_point", 0.0)
        if before is None or "torso" in result.iterations:         # a cold fit: start afresh
            since = 0 if before is not None else self._stagger(tid)
            self.tracks[tid] = _Track(tid, result, keypoints, stamp_ns, since_cold=since,
                                      reference=per_point)
            return
        doubt = doubtful(result, self.fitter.config)
        rate = self.config.reference_rate
        reference = before.reference if doubt else (1 - rate) * before.reference + rate * per_point
        self.tracks[tid] = _Track(
            tid, result, keypoints, stamp_ns, before.result, before.stamp_ns,
            0 if "cold_torso" in result.iterations else before.since_cold + 1, reference,
            doubt and "cold_torso" not in result.iterations)

    def _stagger(self, track_id: int) -> int:
        """A new track's first count: tracks that start together are checked on different
        frames (so one frame does not carry several cold fits)."""
        every = max(self.config.cold_check_every, 1)
        return -((track_id * 7) % every) // 2

    # --- the step ------------------------------------------------------------------------------

    def step(self, stamp_ns: int, keypoints, layout: str, camera: Camera,
             track_ids: list[str] | None = None, with_vertices: bool = False) -> list[FitResult]:
        cfg = self.config
        stamp_ns = int(stamp_ns)
        kp = np.asarray(keypoints, dtype=np.float64)
        if kp.size == 0:
            kp = kp.reshape(0, 0, 3)
        # time jumps and layout changes reset everything
        last = self._last_stamp_ns
        if last is not None and (stamp_ns < last or stamp_ns - last > cfg.max_stamp_jump_s * 1e9):
            self.reset()
            self.resets += 1
        if self._layout is not None and layout != self._layout and self.tracks:
            self.reset()
            self.resets += 1
        self._layout = layout
        self._last_stamp_ns = stamp_ns
        # expire stale tracks
        for tid in [t for t, tr in self.tracks.items()
                    if stamp_ns - tr.stamp_ns > cfg.max_age_s * 1e9]:
            del self.tracks[tid]
        people = kp.shape[0]
        if track_ids is not None and len(track_ids) == people:
            ids: list[int | None] = [self._external_id(t) for t in track_ids]
            matched = [i if i in self.tracks else None for i in ids]
        else:
            matched = self._match_by_keypoints(kp, layout) if people else []
            ids = list(matched)
        init: list[FitResult | None] = [None] * people
        if cfg.warm_start:
            warm = [p for p, m in enumerate(matched) if m is not None]
            for p, start in zip(warm, predicted([self.tracks[matched[p]] for p in warm],
                                                stamp_ns, cfg.velocity_gain)):
                init[p] = start
        cold = [self._cold_check(self.tracks[m]) if m is not None else None for m in matched]
        results = self.fitter.fit(kp, layout, camera, init=init, cold=cold,
                                  with_vertices=with_vertices) if people else []
        for p, result in enumerate(results):
            if not result.fitted:
                continue
            tid = ids[p] if ids[p] is not None else self._new_id()
            result.track_id = tid
            self._remember(tid, result, kp[p].copy(), stamp_ns)
        if len(self.tracks) > cfg.max_tracks:
            oldest = sorted(self.tracks.values(), key=lambda t: t.stamp_ns)
            for track in oldest[:len(self.tracks) - cfg.max_tracks]:
                del self.tracks[track.track_id]
        return results
