"""The benchmark's PNG plots: error per action, latency, a sheet of typical fits."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from mfpm_ros.bench import metrics as M
from mfpm_ros.bench.run import MethodRuns
from mfpm_ros.bench.score import _view_class


def write_plots(result: dict, runs: dict, clips: dict, plot_dir: Path, fit_model) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    plot_dir.mkdir(parents=True, exist_ok=True)
    written = []
    from mfpm_ros.bench.score import flat_methods
    settings = list(result["settings"])
    widest = max(len(result["settings"][s].get("columns", result["actions"])) for s in settings)
    # 1. Error per action and method.
    fig, axes = plt.subplots(len(settings), 1, figsize=(max(8, 1.1 * widest + 2), 3.6 * len(settings)),
                             squeeze=False)
    for ax, s in zip(axes[:, 0], settings):
        ms = flat_methods(result["settings"][s]["methods"])
        actions = result["settings"][s].get("columns", result["actions"])
        w = 0.8 / max(1, len(ms))
        for k, (m, d) in enumerate(ms.items()):
            vals = [d["pa_mpjpe_mm"].get(a) or np.nan for a in actions]
            ax.bar(np.arange(len(actions)) + (k - (len(ms) - 1) / 2) * w, vals, w, label=m)
        ax.set_xticks(np.arange(len(actions)))
        ax.set_xticklabels(actions, rotation=20, fontsize=8)
        ax.set_ylabel(f"PA-MPJPE (mm, {result['settings'][s].get('pa_joints', '14 joints')})",
                      fontsize=8)
        ax.set_title(f"{s}: error per action")
        ax.legend(fontsize=7, ncol=len(ms))
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    p = plot_dir / "error_per_action.png"
    fig.savefig(p, dpi=110); plt.close(fig); written.append(str(p))
    # 2. Latency distribution.
    fig, ax = plt.subplots(figsize=(8, 3.8))
    data, labels = [], []
    for s in settings:
        for m, run in runs[s].items():
            tracking = m.startswith("mfpm_tracking")
            if run.cold_ms and not tracking:
                data.append(run.cold_ms); labels.append(f"{m}\ncold ({s})")
            if tracking and run.warm_ms:
                data.append(run.warm_ms); labels.append(f"{m.replace('mfpm_', '')}\nwarm ({s})")
    if data:
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(labels) + 1))
        ax.set_xticklabels(labels, fontsize=6)
        ax.set_yscale("log")
        ax.set_ylabel("latency per frame, 1 person (ms)")
        ax.axhline(500, color="r", ls="--", lw=0.8); ax.axhline(20, color="g", ls="--", lw=0.8)
        ax.set_title("Fit latency (red: cold target 500 ms, green: warm target 20 ms)")
        ax.grid(axis="y", alpha=0.3, which="both")
    fig.tight_layout()
    p = plot_dir / "latency.png"
    fig.savefig(p, dpi=110); plt.close(fig); written.append(str(p))
    # 3. A sheet of fits.
    p = plot_dir / "fits.png"
    if _fit_sheet(runs, clips, p, fit_model):
        written.append(str(p))
    return written


def _fit_sheet(runs: dict, clips: dict, path: Path, fit_model, n: int = 6) -> bool:
    """A few typical mfpm fits, one 3D panel each (mfpm_ros.bench.figure, the demo's picture):
    the fitted mesh standing in the synthetic camera's world, the truth, the detections."""
    import torch
    from mfpm_ros.bench.figure import Moment, PersonView, draw_moments
    from mfpm_ros.model.forward import KeypointForward
    from msg_adapters.frames import world_from_optical
    picks = []
    used_actions: set[str] = set()
    for s in runs:
        run = runs[s].get("mfpm") or runs[s].get("mfpm (open)") or MethodRuns()
        rec = [r for r in run.records if r.fitted]
        if not rec:
            continue
        # Typical fits, not the best or worst: per view class (front, side, back) the record
        # whose error is nearest the method's median, each from an action not shown yet.
        pa = np.array([M.pa_mpjpe(r.pred, r.gt) for r in rec])
        med = float(np.median(pa))
        cls = [_view_class(r.gt) for r in rec]
        for v in ("front", "side", "back")[: max(1, n // len(runs))]:
            cand = [i for i in range(len(rec)) if cls[i] == v and rec[i].action not in used_actions]
            cand = cand or [i for i in range(len(rec)) if cls[i] == v] or list(range(len(rec)))
            i = min(cand, key=lambda i: abs(pa[i] - med))
            used_actions.add(rec[i].action)
            picks.append((s, rec[i]))
    if not picks:
        return False
    kf = KeypointForward(fit_model)
    faces = np.asarray(fit_model.faces)
    moments = []
    for s, r in picks:
        clip = clips[s][r.action][r.clip]
        seq = clip.seq
        x = torch.as_tensor(r.params[None], dtype=fit_model.dtype)
        with torch.no_grad():
            v = kf.vertices(x[:, :10], x[:, 10:13], x[:, 13:82], x[:, 82:85])[0].double().numpy()
        cam = seq.fit_camera
        moments.append(Moment(
            title=(f"{s}: {r.action}, view {clip.view_deg:.0f} deg\nPA-MPJPE "
                   f"{M.pa_mpjpe(r.pred, r.gt):.0f} mm, facing error "
                   f"{M.facing_error_deg(r.pred, r.gt):.0f} deg"),
            world_from_camera=world_from_optical(seq.camera_height_m, seq.camera_pitch_rad),
            people=[PersonView(joints=r.pred, colour=(0.55, 0.7, 0.95), triangles=v[faces],
                               truth=r.gt)],
            keypoints=[seq.frames[r.frame].keypoints[0]],
            intrinsics=(cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height)))
    draw_moments(moments, path, title="mfpm: typical fits (error nearest the median)")
    return True
