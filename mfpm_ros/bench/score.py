"""Scoring: per-action and overall metrics of one method, and the targets the benchmark checks."""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from mfpm_ros.bench import metrics as M
from mfpm_ros.bench.run import MethodRuns


def _mean(x) -> float | None:
    x = np.asarray(list(x), dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else None


def _max(x) -> float | None:
    x = np.asarray(list(x), dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(x.max()) if x.size else None


def _pct(x, q) -> float | None:
    v = M.percentile(x, q)
    return None if not math.isfinite(v) else v


def _view_angle_deg(gt: np.ndarray) -> np.ndarray:
    """Angle between the true body's facing and the direction to the camera, degrees.
    gt (25,3) -> float or (B,25,3) -> (B,)."""
    g = np.asarray(gt, dtype=np.float64)
    to_cam = -g[..., M.MID_HIP, :] / np.linalg.norm(g[..., M.MID_HIP, :], axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip((M.facing_direction(g) * to_cam).sum(-1), -1, 1)))


def _view_class(gt: np.ndarray) -> str:
    """'front' (< 45 deg), 'side' (45-135 deg) or 'back' (> 135 deg) for one body (25,3)."""
    a = float(_view_angle_deg(gt))
    return "front" if a < 45 else ("side" if a <= 135 else "back")


def flat_methods(methods: dict) -> dict[str, dict]:
    """A setting's ``methods`` as {row label: scores}: ``mfpm`` for a method run with one pose
    prior, ``mfpm (open)`` / ``mfpm (ranges)`` where the setting ran several (``methods.<method>
    .<prior>`` in the JSON)."""
    out = {}
    for m, d in methods.items():
        if "pa_mpjpe_mm" in d:
            out[m] = d
        else:
            out.update({f"{m} ({prior})": scores for prior, scores in d.items()})
    return out


def default_methods(methods: dict, prior: str = "open") -> dict[str, dict]:
    """{method: scores} of one prior (``prior`` where a setting ran several)."""
    return {m: (d if "pa_mpjpe_mm" in d else d.get(prior, next(iter(d.values()))))
            for m, d in methods.items()}


def score(run: MethodRuns, actions: Sequence[str], pa_joints=M.EVAL14) -> dict:
    """Per-action and overall metrics of one method (JSON-ready; None where there is no data).
    ``pa_joints``: the BODY_25 joints of ``pa_mpjpe_mm`` (default the 14 evaluation joints; the
    sum is always over those 14)."""
    per = {a: [r for r in run.records if r.action == a] for a in actions}
    out: dict = {k: {} for k in ("pa_mpjpe_mm", "pa_mpjpe_sum14_mm", "max_sum14_mm", "max_pa_mpjpe_mm",
                                 "mpjpe_pelvis_mm", "flip_rate_per_action", "head_err_deg_per_action",
                                 "facing_err_deg_per_action", "frames_per_action",
                                 "fit_failures_per_action", "pa_mpjpe_head_visible_mm")}
    all_pa, all_sum, all_pel, all_flip, all_head, all_face, all_vis = [], [], [], [], [], [], []
    for a in actions:
        rec = [r for r in per[a] if r.fitted]
        out["frames_per_action"][a] = len(per[a])
        out["fit_failures_per_action"][a] = len(per[a]) - len(rec)
        if rec:
            pred = np.stack([r.pred for r in rec])
            gt = np.stack([r.gt for r in rec])
            pa = np.atleast_1d(M.pa_mpjpe(pred, gt, pa_joints))
            sm = np.atleast_1d(M.pa_sum14(pred, gt))
            pel = np.atleast_1d(M.mpjpe_pelvis(pred, gt))
            face = np.atleast_1d(M.facing_error_deg(pred, gt))
            flip = np.atleast_1d(M.is_flip(pred, gt)).astype(float)
            head = np.atleast_1d(M.head_error_deg(pred, gt))
            vis = np.array([r.head_visible for r in rec])
        else:
            vis = np.zeros(0, bool)
            pa = sm = pel = face = flip = head = np.zeros(0)
        out["pa_mpjpe_mm"][a] = _mean(pa)
        out["pa_mpjpe_sum14_mm"][a] = _mean(sm)
        out["max_sum14_mm"][a] = _max(sm)
        out["max_pa_mpjpe_mm"][a] = _max(pa)
        out["mpjpe_pelvis_mm"][a] = _mean(pel)
        # Frames where the detector saw at least 3 of the 5 head points: where a head term
        # can act at all (Table 2's comparison).
        out["pa_mpjpe_head_visible_mm"][a] = _mean(pa[vis]) if vis.any() else None
        all_vis += list(pa[vis])
        out["flip_rate_per_action"][a] = _mean(flip)
        out["head_err_deg_per_action"][a] = _mean(head)
        out["facing_err_deg_per_action"][a] = _mean(face)
        all_pa += list(pa); all_sum += list(sm); all_pel += list(pel)
        all_flip += list(flip); all_head += list(head); all_face += list(face)
    # By viewpoint: the true body's facing relative to the direction to the camera
    # (front < 45 deg <= side <= 135 deg < back), where flips are expected.
    ok = [r for r in run.records if r.fitted]
    out["by_view"] = {}
    if ok:
        pred = np.stack([r.pred for r in ok])
        gt = np.stack([r.gt for r in ok])
        ang = _view_angle_deg(gt)
        cls = np.where(ang < 45, "front", np.where(ang <= 135, "side", "back"))
        pa_all = np.atleast_1d(M.pa_mpjpe(pred, gt, pa_joints))
        flip_all = np.atleast_1d(M.is_flip(pred, gt)).astype(float)
        head_all = np.atleast_1d(M.head_error_deg(pred, gt))
        for v in ("front", "side", "back"):
            sel = cls == v
            out["by_view"][v] = {"frames": int(sel.sum()), "pa_mpjpe_mm": _mean(pa_all[sel]),
                                 "flip_rate": _mean(flip_all[sel]), "head_err_deg": _mean(head_all[sel])}
    # By body group, where the setting has several (proportions: children, narrow and wide
    # shoulders, short and long torsos).
    groups = sorted({r.body for r in run.records})
    if groups != ["adult"]:
        out["by_body"] = {}
        for g in groups:
            rec = [r for r in ok if r.body == g]
            entry = {"frames": sum(1 for r in run.records if r.body == g),
                     "fit_failures": sum(1 for r in run.records if r.body == g and not r.fitted),
                     "pa_mpjpe_mm": None, "flip_rate": None, "facing_err_deg": None,
                     "head_err_deg": None}
            if rec:
                pred = np.stack([r.pred for r in rec])
                gt = np.stack([r.gt for r in rec])
                entry.update(
                    pa_mpjpe_mm=_mean(np.atleast_1d(M.pa_mpjpe(pred, gt))),
                    flip_rate=_mean(np.atleast_1d(M.is_flip(pred, gt)).astype(float)),
                    facing_err_deg=_mean(np.atleast_1d(M.facing_error_deg(pred, gt))),
                    head_err_deg=_mean(np.atleast_1d(M.head_error_deg(pred, gt))))
            out["by_body"][g] = entry
    # "mean" over frames of all actions (each action has the same number of frames).
    out["pa_mpjpe_mm"]["mean"] = _mean(all_pa)
    out["pa_mpjpe_sum14_mm"]["mean"] = _mean(all_sum)
    out["max_sum14_mm"]["mean"] = _mean(v for k, v in out["max_sum14_mm"].items() if v is not None)
    out["max_pa_mpjpe_mm"]["mean"] = _mean(v for k, v in out["max_pa_mpjpe_mm"].items() if v is not None)
    out["mpjpe_pelvis_mm"]["mean"] = _mean(all_pel)
    out["pa_mpjpe_head_visible_mm"]["mean"] = _mean(all_vis)
    out["flip_rate"] = _mean(all_flip) if all_flip else 0.0
    out["head_err_deg"] = _mean(all_head)
    out["facing_err_deg"] = _mean(all_face)
    out["frames"] = len(run.records)
    out["fit_failures"] = sum(1 for r in run.records if not r.fitted)
    its = [r.iterations for r in run.records]
    out["iterations"] = {"mean": _mean(its), "p50": _pct(its, 50), "max": _max(its)}
    out["latency_ms"] = {"cold_p50": _pct(run.cold_ms, 50), "cold_p95": _pct(run.cold_ms, 95),
                         "warm_p50": _pct(run.warm_ms, 50), "warm_p95": _pct(run.warm_ms, 95),
                         "cold_n": len(run.cold_ms), "warm_n": len(run.warm_ms)}
    if run.tracking_ms:
        out["latency_ms"].update({"tracking_p50": _pct(run.tracking_ms, 50),
                                  "tracking_p95": _pct(run.tracking_ms, 95),
                                  "tracking_n": len(run.tracking_ms)})
        out["warm_fallback_rate"] = run.fallbacks / len(run.tracking_ms)
    return out


def lifter_targets(setting: str, ms: dict) -> list[dict]:
    """The learned initial pose's targets: mfpm from the lifter at least 15 % below mfpm from
    the torso (synthetic settings), its cold fit p50 at most 50 ms per person; on real motion
    mfpm at most 45 mm and lifter_only at most 60 mm PA-MPJPE, flips below 1 %, head error at
    most 15 degrees."""
    out = []
    if setting == "real-motion":
        limits = (("mfpm", "pa_mpjpe", 45.0), ("lifter_only", "pa_mpjpe", 60.0),
                  ("mfpm", "flip_rate", 0.01), ("mfpm", "head_err_deg", 15.0))
        for method, key, limit in limits:
            if method not in ms:
                continue
            value = ms[method]["pa_mpjpe_mm"]["mean"] if key == "pa_mpjpe" else ms[method][key]
            if value is None:
                continue
            unit = {"pa_mpjpe": "mm PA-MPJPE", "flip_rate": "flip rate", "head_err_deg": "deg head error"}[key]
            shown = f"{100 * limit:.0f} %" if key == "flip_rate" else f"{limit:g}"
            out.append({"setting": setting, "target": f"{method} {unit} {'<' if key == 'flip_rate' else '<='} {shown}",
                        "pass": value < limit if key == "flip_rate" else value <= limit,
                        "figures": {method: value}})
    if "mfpm" in ms and "mfpm_init_torso" in ms and setting != "real-motion":
        lifted, torso = ms["mfpm"]["pa_mpjpe_mm"]["mean"], ms["mfpm_init_torso"]["pa_mpjpe_mm"]["mean"]
        if lifted is not None and torso is not None:
            out.append({"setting": setting, "target": "mfpm PA-MPJPE >= 15 % below mfpm_init_torso",
                        "pass": lifted <= 0.85 * torso,
                        "figures": {"mfpm": lifted, "mfpm_init_torso": torso,
                                    "reduction": 1 - lifted / torso if torso else None}})
    if "mfpm" in ms and ms["mfpm"]["latency_ms"]["cold_p50"] is not None:
        p50 = ms["mfpm"]["latency_ms"]["cold_p50"]
        out.append({"setting": setting, "target": "cold p50 <= 50 ms per person (mfpm)",
                    "pass": p50 <= 50, "figures": {"cold_p50": p50}})
    return out


def check_targets(settings: dict, actions: Sequence[str]) -> list[dict]:
    """The issue's targets, evaluated on this run (every miss is listed with its figures)."""
    out = []
    for s, block in settings.items():
        ms = default_methods(block["methods"])
        columns = block.get("columns", actions)
        out += lifter_targets(s, ms)
        if "mfpm" in block["methods"] and "open" in block["methods"]["mfpm"] \
                and "ranges" in block["methods"]["mfpm"]:
            out += _prior_targets(s, block["methods"], columns)
        if not all(k in ms for k in ("smplify", "mfpm")):
            continue
        actions = columns
        mf, sp = ms["mfpm"], ms["smplify"]
        worse = [a for a in actions if mf["pa_mpjpe_mm"].get(a) is not None and sp["pa_mpjpe_mm"].get(a) is not None
                 and not mf["pa_mpjpe_mm"][a] < sp["pa_mpjpe_mm"][a]]
        out.append({"setting": s, "target": "mfpm PA-MPJPE < smplify on every action",
                    "pass": not worse,
                    "figures": {a: [mf["pa_mpjpe_mm"][a], sp["pa_mpjpe_mm"][a]] for a in worse}})
        if "mfpm_no_head" in ms:
            nh = ms["mfpm_no_head"]
            # Scored on the frames where the head was detected (>= 3 of 5 head points), per
            # action; actions with no such frame are skipped.
            key = "pa_mpjpe_head_visible_mm"
            head_actions = [a for a in actions if mf[key].get(a) is not None and nh[key].get(a) is not None]
            worse = [a for a in head_actions if not mf[key][a] < nh[key][a]]
            out.append({"setting": s, "target": "mfpm PA-MPJPE < mfpm_no_head where the head is visible",
                        "pass": not worse, "actions": head_actions,
                        "figures": {a: [mf[key][a], nh[key][a]] for a in worse}})
        out.append({"setting": s, "target": "mfpm flip rate < 2 %", "pass": mf["flip_rate"] < 0.02,
                    "figures": {"mfpm": mf["flip_rate"]}})
        if mf["head_err_deg"] is not None and sp["head_err_deg"] is not None:
            out.append({"setting": s, "target": "mfpm head error >= 30 % below smplify",
                        "pass": mf["head_err_deg"] <= 0.7 * sp["head_err_deg"],
                        "figures": {"mfpm": mf["head_err_deg"], "smplify": sp["head_err_deg"],
                                    "reduction": 1 - mf["head_err_deg"] / sp["head_err_deg"]
                                    if sp["head_err_deg"] else None}})
        if s == "proportions" and "mismatch" in settings and "mfpm" in settings["mismatch"]["methods"]:
            out += _proportions_targets(mf, default_methods(settings["mismatch"]["methods"])["mfpm"])
        # mfpm's cold p50 target is the learned start's (lifter_targets: 50 ms per person)
        if "mfpm_tracking" in ms and ms["mfpm_tracking"]["latency_ms"]["warm_p50"] is not None:
            w = ms["mfpm_tracking"]["latency_ms"]["warm_p50"]
            out.append({"setting": s, "target": "warm p50 <= 20 ms (mfpm_tracking)",
                        "pass": w <= 20, "figures": {"warm_p50": w}})
    return out


def _proportions_targets(mf: dict, mismatch: dict) -> list[dict]:
    """Bodies far from the adult mean against the mismatch setting's adults: mfpm PA-MPJPE
    within 1.2x, children (reported apart) within 1.3x, flips below 1 %."""
    ref = mismatch["pa_mpjpe_mm"]["mean"]
    if ref is None or mf["pa_mpjpe_mm"]["mean"] is None:
        return []
    out = [{"setting": "proportions", "target": "mfpm PA-MPJPE <= 1.2 x mismatch",
            "pass": mf["pa_mpjpe_mm"]["mean"] <= 1.2 * ref,
            "figures": {"proportions": mf["pa_mpjpe_mm"]["mean"], "mismatch": ref,
                        "ratio": mf["pa_mpjpe_mm"]["mean"] / ref}},
           {"setting": "proportions", "target": "mfpm flip rate < 1 %",
            "pass": mf["flip_rate"] < 0.01, "figures": {"mfpm": mf["flip_rate"]}}]
    child = mf.get("by_body", {}).get("child", {}).get("pa_mpjpe_mm")
    if child is not None:
        out.append({"setting": "proportions", "target": "mfpm PA-MPJPE of children <= 1.3 x mismatch",
                    "pass": child <= 1.3 * ref,
                    "figures": {"child": child, "mismatch": ref, "ratio": child / ref}})
    return out


def _prior_targets(setting: str, methods: dict, columns: Sequence[str]) -> list[dict]:
    """The open pose prior's targets (a setting that ran both priors): PA-MPJPE of mfpm at least
    20 % below the ranges prior overall and lower in every column, flips below 1 %, the head
    error not worse; mfpm_tracking at or below 55 mm; mfpm not worse than mfpm_no_head; cold and
    warm latency not more than 10 % above the ranges prior's in the same run."""
    op, rg = methods["mfpm"]["open"], methods["mfpm"]["ranges"]
    pa_o, pa_r = op["pa_mpjpe_mm"], rg["pa_mpjpe_mm"]
    out = [{"setting": setting, "target": "mfpm open prior PA-MPJPE >= 20 % below ranges prior",
            "pass": pa_o["mean"] is not None and pa_o["mean"] <= 0.8 * pa_r["mean"],
            "figures": {"open": pa_o["mean"], "ranges": pa_r["mean"],
                        "reduction": 1 - pa_o["mean"] / pa_r["mean"] if pa_r["mean"] else None}}]
    worse = [c for c in columns if pa_o.get(c) is not None and pa_r.get(c) is not None
             and not pa_o[c] < pa_r[c]]
    out.append({"setting": setting, "target": "mfpm open prior lower PA-MPJPE in every group",
                "pass": not worse, "figures": {c: [pa_o[c], pa_r[c]] for c in worse}})
    out.append({"setting": setting, "target": "mfpm open prior flips < 1 %",
                "pass": op["flip_rate"] < 0.01, "figures": {"open": op["flip_rate"]}})
    if op["head_err_deg"] is not None and rg["head_err_deg"] is not None:
        out.append({"setting": setting, "target": "mfpm open prior head error not worse",
                    "pass": op["head_err_deg"] <= rg["head_err_deg"],
                    "figures": {"open": op["head_err_deg"], "ranges": rg["head_err_deg"]}})
    if "mfpm_tracking" in methods and "open" in methods["mfpm_tracking"]:
        tr = methods["mfpm_tracking"]["open"]["pa_mpjpe_mm"]["mean"]
        out.append({"setting": setting, "target": "mfpm_tracking open prior PA-MPJPE <= 55 mm",
                    "pass": tr is not None and tr <= 55.0, "figures": {"open": tr}})
    if "mfpm_no_head" in methods and "open" in methods["mfpm_no_head"]:
        nh = methods["mfpm_no_head"]["open"]["pa_mpjpe_mm"]["mean"]
        out.append({"setting": setting, "target": "mfpm not worse than mfpm_no_head (open prior)",
                    "pass": pa_o["mean"] <= nh, "figures": {"mfpm": pa_o["mean"],
                                                             "mfpm_no_head": nh}})
    for key, method in (("cold_p50", "mfpm"), ("warm_p50", "mfpm_tracking")):
        if method not in methods or "open" not in methods[method]:
            continue
        a = methods[method]["open"]["latency_ms"][key]
        b = methods[method]["ranges"]["latency_ms"][key]
        if a is not None and b is not None:
            out.append({"setting": setting, "target": f"{key} open prior <= 1.1 x ranges ({method})",
                        "pass": a <= 1.1 * b, "figures": {"open": a, "ranges": b}})
    return out
