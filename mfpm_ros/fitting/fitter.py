"""Fitter: MFPM fits of all people of one frame, batched; never raises for bad detections.

``Fitter(model, config, gmm_path).fit(keypoints (P,K,3), layout, camera, init=..., with_vertices)``
returns one :class:`FitResult` per person, in input order. Keypoints with confidence at or below
``config.min_confidence``, NaN/inf coordinates or outside the image are ignored. A person with
too few usable torso points (or a degenerate torso) is returned ``fitted=False`` with the
reason, all arrays zero (finite: nothing NaN ever leaves the fitter). The fit is deterministic:
no random numbers, a fixed iteration schedule, per-person convergence.

Internally everything runs in float64 on a float64 copy of the model (the forward is dominated
by per-operation overhead, so float64 costs little and keeps finite-difference Jacobians and
1e6-pixel coordinates accurate).
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from mfpm_ros.model.body_model import SMPL_JOINT_NAMES, BodyModel
from mfpm_ros.model.forward import KeypointForward
from mfpm_ros.model.keypoints import (END_POINTS, HEAD_POINTS, LAYOUTS, TORSO_POINTS, keypoint_mask,
                         keypoint_regressor, keypoint_rotation_joints)
from mfpm_ros.geometry import Camera
from . import energy as E
from . import init as I
from . import priors as Pr
from . import stages as S
from .config import FitConfig
from .objective import (BETAS, NUM_PARAMS, ORIENT, POSE, TRANSL, FrameTargets, FreeColumns,
                        TermsAt, pose_index)

NUM_BETAS = 10
HEAD_JOINTS = ("neck", "head")
# Joints the keypoints of a layout cannot see (wrists and hands: BODY_25/COCO have no hand
# points) are found numerically per layout and kept at zero; neck and head move in stage 4.


@dataclass
class FitResult:
    """One person's fit, what the message builders and ``mfpm_fit`` read. Arrays are float64; all finite (zeros and identity
    rotations when not fitted).

    ``energy`` (final values; image terms in reference px^2, see config.py): ``joints`` (E_B),
    ``head`` (E_H, reported also when the head stage is off), ``orientation`` (E_o, reference
    px), ``pose_prior``, ``range`` (L-BFGS/Adam only: LM keeps the ranges as hard bounds),
    ``angle_prior``, ``shape_prior``, ``interpenetration``, ``temporal`` and ``lifter_pull``
    (warm fits; FitConfig.warm_lifter_pull), ``total`` (the sum of the minimised terms),
    ``mean_reproj_px`` (confidence-weighted mean error of the E_B keypoints, image px),
    ``joints_per_point`` (E_B / sum of confidences),
    ``reference_per_point`` (the track's usual level of it, passed in with the warm start: see
    ``Tracker``; a cold fit's own), and for a person fitted in two
    orientations the rejected one's score: ``orientation_other`` (its E_o, MFPM's test) or
    ``total_other`` (its total energy).
    ``timing_ms``: ``torso``, ``orientation``, ``body``, ``head`` (cold), ``warm``, ``total``
    (wall time of the batched stage / of the whole ``fit`` call).
    ``iterations``: LM iterations per stage (``torso``, ``body`` summed over the annealing
    steps, ``head``, ``warm``), ``orientation_candidates`` (1 or 2 orientations fitted); a warm
    fit kept over a cold refit lists the refit's as ``cold_<stage>``.
    """
    fitted: bool
    reason: str                      # '' when fitted
    betas: np.ndarray                # (10,)
    global_orient: np.ndarray        # (3,) axis-angle, camera optical frame
    body_pose: np.ndarray            # (69,) axis-angle, SMPL order
    transl: np.ndarray               # (3,) metres, camera optical frame
    joints3d: np.ndarray             # (25,3) BODY_25 order, metres, camera optical frame
    joint_rotations: np.ndarray      # (25,3,3) global rotation per BODY_25 keypoint
    energy: dict[str, float] = field(default_factory=dict)
    timing_ms: dict[str, float] = field(default_factory=dict)
    iterations: dict[str, int] = field(default_factory=dict)
    vertices: np.ndarray | None = None   # (V,3) surface vertices, only when asked
    track_id: int | None = None

    @classmethod
    def not_fitted(cls, reason: str) -> "FitResult":
        return cls(fitted=False, reason=reason, betas=np.zeros(10), global_orient=np.zeros(3),
                   body_pose=np.zeros(69), transl=np.zeros(3), joints3d=np.zeros((25, 3)),
                   joint_rotations=np.tile(np.eye(3), (25, 1, 1)))

    def params(self) -> np.ndarray:
        """(85,) = betas, global_orient, body_pose, transl."""
        return np.concatenate([self.betas, self.global_orient, self.body_pose, self.transl])


@dataclass
class LayoutInfo:
    """Everything the stages need to know about one keypoint layout on this model."""
    name: str
    names: tuple[str, ...]
    regressor: torch.Tensor          # (K, 24+L) float64
    producible: np.ndarray           # (K,) bool: the model has this keypoint
    torso_rows: np.ndarray           # (4,) left_shoulder, right_shoulder, left_hip, right_hip
    body_rows_t: torch.Tensor        # E_B keypoints: everything but the head points
    head_rows_t: torch.Tensor        # E_H keypoints: the head points this layout has
    end_rows_t: torch.Tensor         # E_o keypoints: wrists, ankles
    torso_rows_t: torch.Tensor
    body_free: torch.Tensor          # parameter indices moved in stage 3
    head_free: torch.Tensor          # parameter indices moved in stage 4
    rest_keypoints: np.ndarray       # (K,3) neutral pose, mean shape, no global transform
    rest_root: np.ndarray            # (3,) pelvis in that pose
    rest_torso_centre: np.ndarray    # (3,) mean of mid-shoulders and mid-hips
    shoulder_width: float            # m, 3D, neutral pose
    hip_width: float
    torso_height: float              # mid-shoulders to mid-hips


def torso_measures(torso: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shoulder width, hip width and torso height (mid-shoulders to mid-hips) of torso points
    (..., 4, 3) in ``TORSO_POINTS`` order (left/right shoulder, left/right hip)."""
    ls, rs, lh, rh = (torso[..., i, :] for i in range(4))
    return (np.linalg.norm(ls - rs, axis=-1), np.linalg.norm(lh - rh, axis=-1),
            np.linalg.norm(0.5 * (ls + rs) - 0.5 * (lh + rh), axis=-1))


def _model_as_float64(model: BodyModel, device) -> BodyModel:
    """A float64 copy of the model's tensors (the model given may be float32)."""
    changes = {}
    for f in dataclasses.fields(model):
        value = getattr(model, f.name)
        if isinstance(value, torch.Tensor):
            changes[f.name] = value.detach().to(device=device,
                                                dtype=torch.float64 if value.is_floating_point()
                                                else value.dtype)
    return dataclasses.replace(model, **changes)


def doubtful(result, config: FitConfig) -> bool:
    """Whether a warm fit's joint energy per keypoint is well above its track's usual level
    (``energy['reference_per_point']``): the warm start may have slid into a worse basin."""
    e = result.energy
    return e["joints_per_point"] > config.warm_fallback_energy_ratio * e["reference_per_point"] \
        + config.warm_fallback_energy_floor


def _fit_energy(result) -> float:
    """A fit's energy without the pulls towards the track and the lifter (comparable between
    warm and cold fits)."""
    e = result.energy
    return e.get("total", math.inf) - e.get("temporal", 0.0) - e.get("lifter_pull", 0.0)


def _finite_params(result) -> bool:
    try:
        p = result.params()
    except Exception:  # noqa: BLE001 - a caller's odd object: treat as no init
        return False
    return p.shape == (NUM_PARAMS,) and bool(np.isfinite(p).all())


class Fitter:
    """The MFPM optimiser for one body model (see module docstring).

    ``config`` may be replaced between calls (the node does so when parameters change).
    ``pose_prior``: ``'open'`` (default: the shipped mixture learned from CMU motion capture)
    or ``'ranges'`` (the built-in range + neutral prior); ``gmm_path``: SMPLify's
    ``gmm_08.pkl`` (or any mixture in its layout), used instead of either when given. A bad
    GMM file raises ``ModelFileError``.
    """

    def __init__(self, model: BodyModel, config: FitConfig | None = None,
                 gmm_path: str | None = None, device: str = "cpu",
                 pose_prior: str = "open", lifter=None) -> None:
        self.model = model
        self.pose_prior = "gmm" if gmm_path else pose_prior
        self.config = config if config is not None else FitConfig()
        self.device = torch.device(device)
        self.model64 = _model_as_float64(model, self.device)
        self.forward = KeypointForward(self.model64)
        self.landmark_names = self.forward.landmark_names
        prior_file = Pr.pose_prior_path(pose_prior, gmm_path)
        self.gmm = Pr.load_gmm(prior_file).to(torch.float64, self.device) if prior_file else None
        self._shape_prior_cache: tuple | None = None
        self.spheres = Pr.build_spheres(self.model64).to(torch.float64, self.device)
        lo, hi = Pr.range_limits_rad()
        self.range_lo = torch.as_tensor(lo)
        self.range_hi = torch.as_tensor(hi)
        self.neutral_pose_np = Pr.neutral_pose_rad()
        self.neutral_pose = torch.as_tensor(self.neutral_pose_np)
        self._range_width = self.range_hi - self.range_lo
        self._sigma_cache: tuple | None = None
        self._layouts: dict[str, LayoutInfo] = {}
        self._free_columns: dict[bytes, FreeColumns] = {}
        self._output = keypoint_regressor(self.model64, "body25", self.landmark_names,
                                          allow_missing=True)
        self._output_rotation_joints = torch.as_tensor(keypoint_rotation_joints("body25"))
        self._skin_vertex_ids, _ = model.mesh("full")
        # the learned initial pose (config.init == 'lifter'): a Lifter, a weights path, or None
        # for the packaged weights; loaded now when it is used (a bad file fails here, naming it)
        self._lifter = lifter
        if self.config.init == "lifter":
            self.lifter  # noqa: B018

    @property
    def lifter(self):
        """The lifter cold fits start from (loaded on first use; ``ModelFileError`` for a bad
        weights file)."""
        if self._lifter is None or isinstance(self._lifter, (str, bytes)) or hasattr(
                self._lifter, "__fspath__"):
            from mfpm_ros.lifter import Lifter
            self._lifter = Lifter(self._lifter)
        return self._lifter

    @property
    def lifter_shapes_apply(self) -> bool:
        """Whether the lifter's betas mean something on this model: it is the body model the
        lifter was trained on (else cold fits start from the mean shape)."""
        meta = getattr(self.lifter, "meta", {})
        return meta.get("body_model") == self.model.name and \
            self.model.num_betas == self.lifter.config.num_betas

    @property
    def config(self) -> FitConfig:
        """The configuration the stages use: the one given, with the annealed pose prior
        weights of the prior in use (``FitConfig.for_prior``)."""
        return self._config

    @config.setter
    def config(self, value: FitConfig) -> None:
        self._config = value.for_prior(self.pose_prior)

    @property
    def shape_prior(self) -> Pr.GMMPrior | None:
        """E_beta's mixture for this model and the current config (None: |beta|^2)."""
        key = (self.config.shape_prior_floor_sd, self.config.shape_prior_strength)
        if self._shape_prior_cache is None or self._shape_prior_cache[0] != key:
            prior = Pr.population_prior(self.model, *key)
            self._shape_prior_cache = (key, None if prior is None else
                                       prior.to(torch.float64, self.device))
        return self._shape_prior_cache[1]

    def neutral_sigma(self, config: FitConfig) -> torch.Tensor:
        """(69,) width of the neutral pull per pose component (see FitConfig)."""
        key = (config.neutral_sigma_rad, config.neutral_sigma_range_fraction)
        if self._sigma_cache is None or self._sigma_cache[0] != key:
            if config.neutral_sigma_range_fraction > 0:
                sigma = (config.neutral_sigma_range_fraction * self._range_width).clamp(min=0.05)
            else:
                sigma = torch.full((69,), float(config.neutral_sigma_rad), dtype=torch.float64)
            self._sigma_cache = (key, sigma)
        return self._sigma_cache[1]

    def free_columns(self, free: torch.Tensor) -> FreeColumns:
        """The Jacobian columns of the free parameters ``free`` (n,) (a stage's: a few sets
        per layout), made once."""
        key = free.cpu().numpy().tobytes()
        columns = self._free_columns.get(key)
        if columns is None:
            columns = self._free_columns[key] = FreeColumns(free, torch.float64, self.device)
        return columns

    # --- per-layout setup --------------------------------------------------------------------

    def layout_info(self, layout: str) -> LayoutInfo:
        if layout not in LAYOUTS:
            raise ValueError(f"unknown keypoint layout {layout!r}; known: {sorted(LAYOUTS)}")
        if layout not in self._layouts:
            self._layouts[layout] = self._build_layout(layout)
        return self._layouts[layout]

    def _build_layout(self, layout: str) -> LayoutInfo:
        names = LAYOUTS[layout]
        producible = keypoint_mask(self.model64, layout, self.landmark_names).numpy()
        regressor = keypoint_regressor(self.model64, layout, self.landmark_names,
                                       allow_missing=True)
        rows = lambda wanted: [i for i, n in enumerate(names) if n in wanted and producible[i]]  # noqa: E731
        body_rows = [i for i, n in enumerate(names) if n not in HEAD_POINTS and producible[i]]
        head_rows, end_rows = rows(HEAD_POINTS), rows(END_POINTS)
        torso_rows = [names.index(n) for n in TORSO_POINTS]

        # the rest (neutral) keypoints: torso size for stage 1
        zero = torch.zeros(1, 3, dtype=torch.float64)
        pose = torch.as_tensor(self.neutral_pose_np).unsqueeze(0)
        out = self.forward(torch.zeros(1, NUM_BETAS, dtype=torch.float64), zero, pose, zero)
        rest = (regressor @ torch.cat([out.joints, out.landmarks], 1))[0].numpy()
        root = out.joints[0, 0].numpy()
        ls, rs, lh, rh = (rest[i] for i in torso_rows)
        mid_sh, mid_hip = 0.5 * (ls + rs), 0.5 * (lh + rh)
        shoulders, hips, height = torso_measures(rest[torso_rows])

        # which joints the E_B / E_H keypoints can see: finite differences at a generic pose
        body_joints = self._visible_joints(regressor, body_rows)
        head_joints = self._visible_joints(regressor, head_rows) if head_rows else []
        excluded = {SMPL_JOINT_NAMES.index(n) for n in HEAD_JOINTS}
        body_free = list(range(BETAS.start, BETAS.stop)) + list(range(ORIENT.start, ORIENT.stop))
        for j in body_joints:
            if j not in excluded:
                body_free += pose_index(j)
        body_free += list(range(TRANSL.start, TRANSL.stop))
        head_free = [i for j in sorted(excluded) if j in head_joints for i in pose_index(j)]
        long = lambda a: torch.as_tensor(a, dtype=torch.long)  # noqa: E731
        return LayoutInfo(
            name=layout, names=names, regressor=regressor, producible=producible,
            torso_rows=np.asarray(torso_rows), body_rows_t=long(body_rows),
            head_rows_t=long(head_rows), end_rows_t=long(end_rows), torso_rows_t=long(torso_rows),
            body_free=long(sorted(body_free)), head_free=long(head_free),
            rest_keypoints=rest, rest_root=root, rest_torso_centre=0.5 * (mid_sh + mid_hip),
            shoulder_width=float(shoulders), hip_width=float(hips), torso_height=float(height))

    def _visible_joints(self, regressor: torch.Tensor, rows: list[int]) -> list[int]:
        """SMPL joints (1..23) whose rotation moves any of the keypoint ``rows``."""
        if not rows:
            return []
        gen = torch.Generator().manual_seed(0)
        base = torch.zeros(NUM_PARAMS, dtype=torch.float64)
        base[POSE] = 0.3 * torch.randn(69, generator=gen, dtype=torch.float64)
        base[TRANSL.start + 2] = 3.0
        samples = base.repeat(70, 1)
        samples[1 + torch.arange(69), POSE.start + torch.arange(69)] += 1e-3
        with torch.no_grad():
            out = self.forward(samples[:, BETAS], samples[:, ORIENT], samples[:, POSE],
                               samples[:, TRANSL])
            kp = regressor[rows] @ torch.cat([out.joints, out.landmarks], 1)     # (70,k,3)
        moved = (kp[1:] - kp[0]).abs().amax(dim=(1, 2)).view(23, 3).amax(1) > 1e-9
        return [j + 1 for j in range(23) if bool(moved[j])]

    # --- input cleaning ----------------------------------------------------------------------

    def _clean(self, keypoints: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
        """(P,K,3) -> target (P,K,2) px with missing points zeroed, weight (P,K) >= 0."""
        xy = keypoints[..., :2]
        conf = keypoints[..., 2]
        finite = np.isfinite(xy).all(-1) & np.isfinite(conf)
        xy = np.where(finite[..., None], xy, 0.0)
        conf = np.where(finite, conf, 0.0)
        usable = finite & (conf > self.config.min_confidence) & camera.inside(xy)
        return np.where(usable[..., None], xy, 0.0), np.where(usable, np.minimum(conf, 1.0), 0.0)

    # --- the fit -----------------------------------------------------------------------------

    def fit(self, keypoints, layout: str, camera: Camera, *, init=None, cold=None,
            with_vertices: bool = False) -> list[FitResult]:
        """Fit every person of one frame. keypoints (P,K,3) x px, y px, confidence.

        ``init``: optional list (P,) of previous FitResults (or None) to warm-start from
        (tracking: final stage only, few iterations, temporal smoothness). A warm fit is redone
        cold when it is lost (its mean reprojection error exceeds
        ``config.warm_fallback_rel_error`` of the 2D torso height) or doubtful (its joint energy
        per keypoint is well above that of the track's last cold fit); the cold fit replaces a
        doubtful warm fit only when clearly better. ``cold``: optional list (P,) overriding the
        doubt test per person: True fits cold as well (a check for a track stuck in a wrong
        minimum), False skips the doubt test (a lost fit is still redone), None keeps it.
        Raises ValueError only for an unknown layout or an array whose shape is not (P, K, 3)
        with K the layout's size (a caller error, not bad data).
        """
        threads = self.config.threads
        if threads is not None and threads > 0 and torch.get_num_threads() != threads:
            torch.set_num_threads(threads)     # kept, not restored: see FitConfig.threads
        return self._fit(keypoints, layout, camera, init, with_vertices, cold)

    def _fit(self, keypoints, layout, camera, init, with_vertices, cold_check=None
             ) -> list[FitResult]:
        started = time.perf_counter()
        info = self.layout_info(layout)
        kp = np.asarray(keypoints, dtype=np.float64)
        if kp.ndim == 2 and kp.shape[0] == len(info.names) and kp.shape[1] == 3:
            kp = kp[None]
        if kp.size == 0:
            return []
        if kp.ndim != 3 or kp.shape[1:] != (len(info.names), 3):
            raise ValueError(f"keypoints have shape {kp.shape}; layout {layout!r} needs "
                             f"(P, {len(info.names)}, 3)")
        people = kp.shape[0]
        if not camera.is_valid():
            return [FitResult.not_fitted("invalid camera intrinsics") for _ in range(people)]
        target, weight = self._clean(kp, camera)
        results: list[FitResult | None] = [None] * people
        init = list(init) if init is not None else [None] * people
        warm = [i for i in range(people) if i < len(init) and init[i] is not None
                and getattr(init[i], "fitted", False) and _finite_params(init[i])]
        cold = [i for i in range(people) if i not in warm]
        # LM needs no autograd at all, and inference mode skips its bookkeeping on every one of
        # the many small tensor ops (measured: warm fits 12 % faster); the gradient solvers
        # differentiate the energy, so they keep plain no_grad around it
        quiet = torch.inference_mode if self.config.optimizer == "lm" else torch.no_grad
        with quiet():
            if warm:
                checks = [None] * people if cold_check is None else list(cold_check)
                redo, kept = self._fit_warm(warm, [init[i] for i in warm], info, camera, target,
                                            weight, results, with_vertices,
                                            [checks[i] if i < len(checks) else None for i in warm])
                cold = sorted(cold + redo)
            else:
                kept = {}
            if cold:
                self._fit_cold(cold, info, camera, target, weight, results, with_vertices)
            for i, warm_result in kept.items():
                # a cold refit replaces the doubtful warm fit only when clearly better: the warm
                # fit carries the track's history, the cold one only this frame
                cold_result = results[i]
                if not cold_result.fitted or _fit_energy(cold_result) > \
                        self.config.warm_replace_ratio * _fit_energy(warm_result):
                    warm_result.timing_ms.update({k: v for k, v in cold_result.timing_ms.items()
                                                  if k not in warm_result.timing_ms})
                    warm_result.iterations.update({f"cold_{k}": v for k, v in
                                                   cold_result.iterations.items()})
                    results[i] = warm_result
        total = (time.perf_counter() - started) * 1e3
        for r in results:
            r.timing_ms["total"] = total
        return results

    # cold: all four stages
    def _fit_cold(self, ids, info, camera, target, weight, results, with_vertices):
        cfg = self.config
        t0 = time.perf_counter()
        start = S.torso_init(info, target[ids], weight[ids], camera, cfg, self.neutral_pose_np)
        good = [k for k in range(len(ids)) if start.ok[k]]
        for k in range(len(ids)):
            if not start.ok[k]:
                prev = results[ids[k]]
                results[ids[k]] = FitResult.not_fitted(start.reason[k])
                if prev is not None:       # a failed warm fit's timing stays visible
                    results[ids[k]].timing_ms.update(prev.timing_ms)
        if not good:
            return
        people = [ids[k] for k in good]
        n = len(people)
        begin = I.cold_start(self, info, camera, target[people], weight[people], start, good, cfg)
        owner, alt, by_e_o = begin.owner, begin.second, begin.by_e_o
        body_cfg = I.body_config(cfg)
        all_targets = FrameTargets(torch.as_tensor(target[people]), torch.as_tensor(weight[people]))
        timing = {"torso": 0.0, "orientation": 0.0, "body": 0.0, "head": 0.0}
        # stage 1 (timed from the closed-form start)
        targets = all_targets.select(torch.as_tensor(owner))
        params, used = S.torso_stage(self, info, camera, targets, torch.as_tensor(begin.params),
                                     torch.as_tensor(begin.depth), body_cfg)
        timing["torso"] = (time.perf_counter() - t0) * 1e3
        rows = S.Candidates(n, owner, params, targets, used)
        anchor_weights = None
        if begin.anchor is not None:     # rows.anchor follows the rows as candidates are dropped
            rows.anchor = torch.as_tensor(begin.anchor)
            anchor_weights = I.anchor_weights(cfg)
        pending_e_o = {b for b in range(n) if alt[b] and by_e_o[b]}
        pending_total = {b for b in range(n) if alt[b] and not by_e_o[b]}
        # stage 3, with the MFPM orientation decision after `flip_test_after_steps` steps
        steps = len(body_cfg.pose_prior_weights)
        decide_at = min(max(body_cfg.flip_test_after_steps, 0), steps)
        for step in range(steps + 1):
            if pending_e_o and decide_at == step and cfg.side_on_fitted_shape:
                # people not side-on for the shape fitted so far get both orientations fitted
                # to the end instead (decided by the total energy)
                own = self._not_side_on_for_own_shape(info, rows, pending_e_o,
                                                      start.width_ratios[good])
                pending_e_o -= own
                pending_total |= own
            if pending_e_o and decide_at == step:
                t2 = time.perf_counter()
                score = S.orientation_energy(self, info, camera, rows.targets, rows.params)
                no_ends = rows.targets.weight[:, info.end_rows_t].sum(-1) <= 0
                if bool(no_ends.any()):
                    # no wrist or ankle seen: E_o cannot tell; the fit's E_B decides instead
                    e_b = self._energy(info, camera, rows.targets, rows.params,
                                       min(step, steps - 1), body_cfg).terms()["joints"]
                    score = torch.where(no_ends, e_b, score)
                rows.decide(pending_e_o, score, "orientation_other")
                pending_e_o = set()
                timing["orientation"] += (time.perf_counter() - t2) * 1e3
            if step == steps:
                break
            t2 = time.perf_counter()
            rows.params, used, rows.damping = S.body_step(
                self, info, camera, rows.targets, rows.params, body_cfg, step, rows.damping,
                anchor=None if rows.anchor is None else (rows.anchor, anchor_weights))
            rows.body_iterations = rows.body_iterations + used
            timing["body"] += (time.perf_counter() - t2) * 1e3
        if pending_total:
            # both signs / both orientations fully fitted: the lower total energy is kept
            t2 = time.perf_counter()
            total = self._energy(info, camera, rows.targets, rows.params, steps - 1,
                                 body_cfg).total()
            rows.decide(pending_total, total, "total_other")
            timing["orientation"] += (time.perf_counter() - t2) * 1e3
        params, targets = rows.params, rows.targets
        iters = {"torso": rows.torso_iterations, "body": rows.body_iterations}
        final = None
        # stage 4
        if cfg.use_head_term and len(info.head_rows_t) and len(info.head_free):
            t2 = time.perf_counter()
            anchor = None if rows.anchor is None or cfg.lifter_anchor_head_scale <= 0 else \
                (rows.anchor, cfg.lifter_anchor_head_scale * anchor_weights)
            params, iters["head"], final = S.head_stage(self, info, camera, targets, params,
                                                        I.head_config(cfg), anchor)
            timing["head"] = (time.perf_counter() - t2) * 1e3
        flipped = [bool(alt[b]) for b in range(n)]
        self._finish(people, params, targets, info, camera, results, with_vertices, timing,
                     iters, extra={"orientation_candidates": flipped, "alt": rows.rejected},
                     head=cfg.use_head_term, solved=final)

    def _not_side_on_for_own_shape(self, info, rows, persons: set[int],
                                   width_ratios: np.ndarray) -> set[int]:
        """The persons whose 2D torso widths, side-on against the mean model's (width_ratios
        (n,2)), are not against the widths of the shape their plain row has been fitted to."""
        people = sorted(persons)
        betas = rows.params[people][:, BETAS]
        zero = torch.zeros(len(people), 3, dtype=torch.float64)
        pose = torch.as_tensor(self.neutral_pose_np).expand(len(people), -1)
        out = self.forward(betas, zero, pose, zero)
        rest = (info.regressor[info.torso_rows_t] @ torch.cat([out.joints, out.landmarks], 1))
        shoulders, hips, height = torso_measures(rest.numpy())                     # (m,) each
        own = np.stack([shoulders / info.shoulder_width, hips / info.hip_width], -1) \
            / (height / info.torso_height)[:, None]                      # (m,2) vs the mean
        ratios = width_ratios[people] / own
        side = np.where(np.isnan(ratios), True, ratios < self.config.side_on_ratio).all(-1)
        return {b for b, s in zip(people, side) if not s}

    def _energy(self, info, camera, targets, params, step: int,
                config: FitConfig | None = None) -> E.Energy:
        """The stage-3 energy of annealing step ``step`` (of ``config``'s schedule, default the
        fitter's) at params (B,85), per person."""
        terms = TermsAt(self, info, camera, targets, params.unsqueeze(0))
        energy = S.body_energy(terms, config or self.config, step)
        return E.Energy({name: r[0] for name, r in energy.blocks.items()})

    # warm: final stage only
    def _fit_warm(self, ids, inits, info, camera, target, weight, results, with_vertices, checks):
        cfg = self.config
        t0 = time.perf_counter()
        params = torch.as_tensor(np.stack([r.params() for r in inits]))
        target, weight = target[ids], weight[ids]
        targets = FrameTargets(torch.as_tensor(target), torch.as_tensor(weight))
        enough = (targets.weight[:, info.body_rows_t] > 0).sum(-1) >= 4
        pull = None
        if cfg.warm_lifter_pull > 0 and cfg.init == "lifter":
            lifted = I.lifted_pull(self.lifter, params.numpy(), target, weight, camera, info.name)
            pull = (torch.as_tensor(lifted), S.warm_pull_weights(cfg))
        params, used, solved = S.warm_stage(self, info, camera, targets, params, cfg, pull)
        timing = {"warm": (time.perf_counter() - t0) * 1e3}
        redo, kept = [], {}
        finals = self._finish(ids, params, targets, info, camera, results, with_vertices, timing,
                              {"warm": used}, extra=None, head=cfg.use_head_term, temporal=inits,
                              solved=solved, pull=pull)
        for k, i in enumerate(ids):
            rel = finals[k]
            result = results[i]
            if not bool(enough[k]) or not math.isfinite(rel) or not result.fitted:
                redo.append(i)                 # unusable: the cold fit replaces it
                continue
            doubt = doubtful(result, cfg) if checks[k] is None else checks[k]
            if rel > cfg.warm_fallback_rel_error or doubt:
                redo.append(i)                 # doubtful: refit cold, keep the better
                kept[i] = result
        return redo, kept

    # outputs
    def posed_vertices(self, params, vertex_ids: np.ndarray | None = None) -> np.ndarray:
        """(B, M, 3) posed mesh vertices of packed parameters (B, 85) (tensor or array): the
        skin's, or those of vertex_ids (a display mesh, `BodyModel.mesh`)."""
        params = torch.as_tensor(params, dtype=torch.float64, device=self.device)
        ids = self._skin_vertex_ids if vertex_ids is None else vertex_ids
        return self.forward.vertices(params[:, BETAS], params[:, ORIENT], params[:, POSE],
                                     params[:, TRANSL], ids).cpu().numpy()

    def _finish(self, ids, params, targets, info, camera, results, with_vertices, timing, iters,
                extra, head: bool, temporal=None, solved=None, pull=None) -> list[float]:
        """Fill FitResults for people ``ids`` from their final params (B,85). Returns the
        relative reprojection error (mean px error / 2D torso height) per person. ``solved``:
        the last stage's objective, whose energy is the one reported (not evaluated again when
        it has been at exactly these params)."""
        cfg = self.config
        b = params
        seen = None if solved is None else solved.evaluation_at(params)
        if seen is not None:
            terms, minimised = seen
            out = terms.forward
        else:
            out = self.forward(b[:, BETAS], b[:, ORIENT], b[:, POSE], b[:, TRANSL])
            terms = TermsAt(self, info, camera, targets, params.unsqueeze(0), fwd=out)
            if temporal is None:
                minimised = S.final_energy(terms, cfg, head=head)
            else:
                previous = torch.as_tensor(np.stack([r.params() for r in temporal]))
                minimised = S.warm_energy(terms, cfg, previous, head=head, pull=pull)
        energies = {name: e[0] for name, e in minimised.terms().items()}
        total = minimised.total()[0]
        if not head:           # reported, though not minimised
            energies.update({name: e[0] for name, e in terms.E_H(cfg.head_weight).terms().items()})
        points = torch.cat([out.joints, out.landmarks], 1)
        layout_uv = terms.image_points()[0]                                    # (B,K,2)
        ends = info.end_rows_t
        energies["orientation"] = E.orientation_energy(
            layout_uv[:, ends], targets.target[:, ends], targets.weight[:, ends],
            cfg.reference_height_px / float(camera.height))
        rows = info.body_rows_t
        px_err = E.mean_pixel_error(layout_uv[:, rows], targets.target[:, rows],
                                    targets.weight[:, rows])
        tr = info.torso_rows_t
        torso_uv = layout_uv[:, tr]
        torso_h = torch.linalg.vector_norm(0.5 * (torso_uv[:, 0] + torso_uv[:, 1])
                                           - 0.5 * (torso_uv[:, 2] + torso_uv[:, 3]), dim=-1)
        rel = (px_err / torso_h.clamp(min=1e-9)).tolist()
        per_point = (energies["joints"] / targets.weight[:, rows].sum(-1).clamp(min=1e-9)).tolist()
        names = list(energies)
        values = torch.stack([energies[name] for name in names], 1).tolist()     # (B, terms)
        total, px_err = total.tolist(), px_err.tolist()
        joints25 = (self._output @ points).numpy()
        rotations25 = out.rotations[:, self._output_rotation_joints].numpy()
        verts = self.posed_vertices(b) if with_vertices else None
        p = params.numpy()
        iterations = {name: v.tolist() for name, v in iters.items()}
        for k, i in enumerate(ids):
            energy = dict(zip(names, values[k]))
            energy["total"] = total[k]
            energy["mean_reproj_px"] = px_err[k]
            energy["joints_per_point"] = per_point[k]
            reference = None
            if temporal is not None:
                reference = temporal[k].energy.get("reference_per_point")
            energy["reference_per_point"] = float(reference) if reference is not None and \
                math.isfinite(reference) else energy["joints_per_point"]
            if extra is not None and extra["alt"][k] is not None:
                kind, value = extra["alt"][k]
                if math.isfinite(value):
                    energy[kind] = value
            its = {name: v[k] for name, v in iterations.items()}
            if extra is not None:
                its["orientation_candidates"] = 2 if extra["orientation_candidates"][k] else 1
            arrays_ok = bool(np.isfinite(p[k]).all() and np.isfinite(joints25[k]).all()
                             and np.isfinite(rotations25[k]).all()
                             and all(math.isfinite(v) for v in energy.values()))
            previous = results[i]
            if not arrays_ok:
                result = FitResult.not_fitted("numerical failure (non-finite fit)")
            else:
                result = FitResult(
                    fitted=True, reason="", betas=p[k, BETAS].copy(),
                    global_orient=p[k, ORIENT].copy(), body_pose=p[k, POSE].copy(),
                    transl=p[k, TRANSL].copy(), joints3d=joints25[k].astype(np.float64),
                    joint_rotations=rotations25[k].astype(np.float64), energy=energy,
                    iterations=its, vertices=None if verts is None else verts[k])
            result.timing_ms = dict(previous.timing_ms) if previous is not None else {}
            result.timing_ms.update(timing)
            if previous is not None:
                result.iterations = {**previous.iterations, **result.iterations}
            results[i] = result
        return rel
