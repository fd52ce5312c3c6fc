"""The benchmark's Markdown tables and the run's metadata (machine, code version, memory)."""
from __future__ import annotations

import json
import os
import platform
import resource
from pathlib import Path


def _fmt(v, digits=1) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def markdown_tables(result: dict) -> str:
    lines = []
    actions = result["actions"]
    meta = result.get("meta")
    if meta:
        mc = meta["machine"]
        lines.append(f"Command: `{meta['command']}`  \n"
                     f"Date {meta['date_utc']}; {mc['cpu']}, {mc['affinity_cpus']} CPUs, "
                     f"{mc['memory_gb']} GiB, {mc['platform']}; torch {meta['torch']}, "
                     f"{meta['torch_threads']} thread(s) per fit; {meta['elapsed_s']} s wall, "
                     f"{meta['cpu_s']} s CPU; code {meta['git_commit']} / {meta['source_sha256_16']}.  \n"
                     f"{result['settings'][next(iter(result['settings']))]['frames_per_action']} evaluation "
                     f"frames per action and setting ({meta['rate_hz']:.0f} Hz clips, one frame in "
                     f"{meta['eval_stride']} scored), seed {meta['seed']}; errors over the 14 joints "
                     f"{', '.join(meta['eval_joints'])}.\n")
    from mfpm_ros.bench.score import flat_methods
    for s, block in result["settings"].items():
        ms = flat_methods(block["methods"])
        actions = block.get("columns", result["actions"])
        lines.append(f"## Setting `{s}`\n")
        if block.get("note"):
            lines.append(block["note"] + "\n")
        for key, title, digits in (
                ("pa_mpjpe_mm", f"PA-MPJPE, mean over the {block.get('pa_joints', '14 joints')} (mm)", 1),
                ("pa_mpjpe_sum14_mm", "PA-MPJPE, sum over the 14 joints (mm; the paper's figure, Table 3)", 0),
                ("max_sum14_mm", "Maximum per-frame error, sum over 14 joints (mm; Table 1)", 0),
                ("pa_mpjpe_head_visible_mm", "PA-MPJPE on frames with the head detected (mm; Table 2)", 1),
                ("mpjpe_pelvis_mm", "MPJPE after pelvis alignment (mm)", 1),
                ("flip_rate_per_action", "Front/back flip rate (%)", 1),
                ("head_err_deg_per_action", "Head direction error (deg)", 1)):
            lines.append(f"**{title}**\n")
            lines.append("| method | " + " | ".join(actions) + " | mean |")
            lines.append("|---" * (len(actions) + 2) + "|")
            for m, d in ms.items():
                vals = d[key]
                scale = 100.0 if key == "flip_rate_per_action" else 1.0
                row = [_fmt(None if vals.get(a) is None else vals[a] * scale, digits) for a in actions]
                if key == "flip_rate_per_action":
                    mean = d["flip_rate"] * 100.0
                elif key == "head_err_deg_per_action":
                    mean = d["head_err_deg"]
                else:
                    mean = vals.get("mean")
                lines.append(f"| {m} | " + " | ".join(row) + f" | {_fmt(mean, digits)} |")
            lines.append("")
        lines.append("**By viewpoint (all actions): PA-MPJPE mm / flip % / head deg (frames)**\n")
        lines.append("| method | front | side | back |")
        lines.append("|---|---|---|---|")
        for m, d in ms.items():
            cells = []
            for v in ("front", "side", "back"):
                b = d.get("by_view", {}).get(v)
                cells.append("-" if not b or not b["frames"] else
                             f"{_fmt(b['pa_mpjpe_mm'])} / {_fmt((b['flip_rate'] or 0) * 100)} / "
                             f"{_fmt(b['head_err_deg'])} ({b['frames']})")
            lines.append(f"| {m} | " + " | ".join(cells) + " |")
        lines.append("")
        groups = sorted({g for d in ms.values() for g in d.get("by_body", {})})
        if groups:
            lines.append("**By body (all actions): PA-MPJPE mm / flip % / facing deg (frames)**\n")
            lines.append("| method | " + " | ".join(groups) + " |")
            lines.append("|---" * (len(groups) + 1) + "|")
            for m, d in ms.items():
                cells = []
                for g in groups:
                    b = d.get("by_body", {}).get(g)
                    cells.append("-" if not b or b["pa_mpjpe_mm"] is None else
                                 f"{_fmt(b['pa_mpjpe_mm'])} / {_fmt((b['flip_rate'] or 0) * 100)} / "
                                 f"{_fmt(b['facing_err_deg'])} ({b['frames']})")
                lines.append(f"| {m} | " + " | ".join(cells) + " |")
            lines.append("")
        lines.append("**Summary**\n")
        lines.append("| method | PA-MPJPE mm | sum14 mm | MPJPE-pelvis mm | flip % | head deg | "
                     "cold p50/p95 ms | warm p50/p95 ms | all tracking frames p50/p95 ms (warm fits "
                     "redone cold) | iterations | failures |")
        lines.append("|---" * 11 + "|")
        for m, d in ms.items():
            lat = d["latency_ms"]
            lines.append(
                f"| {m} | {_fmt(d['pa_mpjpe_mm']['mean'])} | {_fmt(d['pa_mpjpe_sum14_mm']['mean'], 0)} | "
                f"{_fmt(d['mpjpe_pelvis_mm']['mean'])} | {_fmt(d['flip_rate'] * 100)} | {_fmt(d['head_err_deg'])} | "
                f"{_fmt(lat['cold_p50'], 0)}/{_fmt(lat['cold_p95'], 0)} | "
                f"{_fmt(lat['warm_p50'], 1)}/{_fmt(lat['warm_p95'], 1)} | "
                + (f"{_fmt(lat.get('tracking_p50'), 1)}/{_fmt(lat.get('tracking_p95'), 1)} "
                   f"({_fmt(100 * d['warm_fallback_rate'], 0)} %) | " if "warm_fallback_rate" in d else "- | ")
                + f"{_fmt(d['iterations']['mean'], 0)} | {d['fit_failures']}/{d['frames']} |")
        lines.append("")
    if result.get("targets"):
        lines.append("## Targets\n")
        lines.append("| setting | target | pass | figures |")
        lines.append("|---|---|---|---|")
        for t in result["targets"]:
            lines.append(f"| {t['setting']} | {t['target']} | {'yes' if t['pass'] else 'NO'} | "
                         f"{json.dumps(_round(t['figures']))} |")
        lines.append("")
    return "\n".join(lines)


def _round(x, nd=3):
    if isinstance(x, float):
        return round(x, nd)
    if isinstance(x, dict):
        return {k: _round(v, nd) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_round(v, nd) for v in x]
    return x


def _machine() -> dict:
    cpu = platform.processor() or ""
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        mem_gb = round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2 ** 30, 1)
    except (ValueError, OSError):
        mem_gb = None
    return {"platform": platform.platform(), "python": platform.python_version(), "cpu": cpu,
            "cpu_count": os.cpu_count(), "memory_gb": mem_gb,
            "affinity_cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None}


def source_digest() -> str:
    """sha256 (first 16 hex) of the fitter, model and generator sources: which code made a run
    (the repository may have uncommitted changes while it is developed)."""
    import hashlib
    root = Path(__file__).resolve().parents[1]          # the mfpm_ros package
    h = hashlib.sha256()
    for p in sorted([*root.glob("fitting/*.py"), *root.glob("model/*.py"), *root.glob("bench/**/*.py")]):
        h.update(str(p.relative_to(root)).encode()); h.update(p.read_bytes())
    return h.hexdigest()[:16]


def _git_commit() -> str | None:
    import subprocess
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=Path(__file__).resolve().parent, capture_output=True, text=True, timeout=10)
        if out.returncode == 0:
            return out.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return None


def peak_rss_mb() -> float:
    """Peak resident set size of this process (Linux ru_maxrss is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
