"""``make lifter``: train the lifting network on the CPU, reproducibly, and write its weights.

    python -m mfpm_ros.lifter.training.train [--data mocap|synthetic] [--steps N] [--batch N]
        [--out mfpm_ros/data/open_lifter.npz] [--png docs/lifter/training.png] [--seed 0]

Samples are generated on the fly (``data.py``) from the poses of the *train* subjects only; a
fixed set of samples of the *test* subjects is scored every ``--eval-every`` steps (PA-MPJPE of
the most likely hypothesis, of the better of the two, flips). Everything is seeded: batch ``i``
is a function of (seed, i) whichever process makes it, the network's initial weights and its
dropout draw from torch's generator seeded once, and one intra-op thread keeps the arithmetic's
order fixed, so a rerun on the same machine and library versions gives the same weights. One
data process beside the trainer uses the second core.

The loss of hypothesis h (``loss_terms``): the mean distance of the 24 joints and 11 landmarks
of the model posed with the predicted rotations and betas from the true ones (pelvis at the
origin, ray frame), plus the squared Frobenius distance of every predicted rotation from the
true one, plus the betas' squared error. The joint term does not punish a rotation that puts the
body where the truth is by another path (a twisted forearm the keypoints cannot see); the
parameter terms keep the rotations near the truth where the joints cannot tell. Hypotheses
(winner takes all, relaxed): the better hypothesis of each sample gets weight 1 - eps, the other
eps, and the scores learn which one was better (cross-entropy).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from mfpm_ros.model.body_model import load_body_model
from mfpm_ros.model.forward import KeypointForward
from mfpm_ros.model.keypoints import keypoint_regressor

from ..network import LifterNet, NetConfig, parameter_count
from ..rotations import matrix_to_axis_angle
from ..weights import default_weights_path, save_weights
from .data import PoseBank, SampleConfig, SampleGenerator

__all__ = ["TrainConfig", "train", "loss_terms", "main"]


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 10000
    batch: int = 256
    lr: float = 1e-3                 # [Martinez] Adam, 1e-3
    lr_final: float = 2e-5           # [ours] cosine decay to this
    warmup: int = 300                # [ours] linear warm-up steps
    weight_decay: float = 1e-5       # [ours]
    point_weight: float = 10.0       # per metre of mean joint/landmark distance [ours]
    rotation_weight: float = 1.0     # per unit squared Frobenius distance [ours]
    betas_weight: float = 0.05       # per unit squared beta error [ours]
    score_weight: float = 0.1        # hypothesis cross-entropy [ours]
    wta_eps: float = 0.05            # relaxed winner-takes-all [ours]
    eval_every: int = 500
    eval_samples: int = 2048
    seed: int = 0
    workers: int = 1                 # data processes beside the trainer

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


class _Batches(torch.utils.data.Dataset):
    """Item i = training batch i (generated in the data process)."""

    def __init__(self, bank: PoseBank, model_path, sample: SampleConfig, seed: int, size: int,
                 count: int):
        self.bank, self.model_path, self.sample = bank, model_path, sample
        self.seed, self.size, self.count = seed, size, count
        self._gen = None

    def __len__(self) -> int:
        return self.count

    def __getitem__(self, index: int) -> dict:
        if self._gen is None:
            torch.set_num_threads(1)
            self._gen = SampleGenerator(self.bank, load_body_model(self.model_path), self.sample,
                                        self.seed)
        return self._gen.batch(index, self.size).tensors()


class Posed:
    """The body model's joints + landmarks for predicted rotations, pelvis at the origin."""

    def __init__(self, model):
        self.forward = KeypointForward(model)
        self.body25 = keypoint_regressor(model, "body25", self.forward.landmark_names)

    def points(self, orient: torch.Tensor, pose: torch.Tensor, betas: torch.Tensor) -> torch.Tensor:
        """orient (N,3,3), pose (N,23,3,3), betas (N,NB) -> (N,24+L,3)."""
        n = orient.shape[0]
        zero = orient.new_zeros(n, 3)
        out = self.forward(betas, zero, matrix_to_axis_angle(pose).reshape(n, 69), zero)
        local = torch.cat([out.joints, out.landmarks], 1)
        return (local - local[:, :1]) @ orient.transpose(1, 2)


def loss_terms(pred: dict, batch: dict, posed: Posed, cfg: TrainConfig) -> dict[str, torch.Tensor]:
    """Per-sample losses (B,) of the network outputs ``pred`` against ``batch``: ``total``,
    ``points`` (m, of the best hypothesis), ``rotation``, ``betas``, ``score``, and ``best`` (B,)."""
    orient, pose = pred["orient"], pred["pose"]                       # (B,H,3,3), (B,H,23,3,3)
    B, H = orient.shape[:2]
    betas = pred["betas"]
    points = posed.points(orient.reshape(B * H, 3, 3), pose.reshape(B * H, 23, 3, 3),
                          betas.repeat_interleave(H, 0)).view(B, H, -1, 3)
    point_err = (points - batch["points"][:, None]).norm(dim=-1).mean(-1)          # (B,H)
    rot_err = ((orient - batch["orient"][:, None]).square().sum((-1, -2))
               + (pose - batch["pose"][:, None]).square().sum((-1, -2)).sum(-1)) / 24.0
    per_h = cfg.point_weight * point_err + cfg.rotation_weight * rot_err
    best = per_h.detach().argmin(1)
    weight = torch.full_like(per_h, cfg.wta_eps / max(H - 1, 1) if H > 1 else 0.0)
    weight.scatter_(1, best[:, None], 1.0 - cfg.wta_eps if H > 1 else 1.0)
    betas_err = (betas - batch["betas"]).square().mean(-1)
    score = torch.nn.functional.cross_entropy(pred["logits"], best, reduction="none") \
        if H > 1 else torch.zeros(B)
    total = (weight * per_h).sum(1) + cfg.betas_weight * betas_err + cfg.score_weight * score
    pick = lambda t: t.gather(1, best[:, None])[:, 0]  # noqa: E731
    return {"total": total, "points": pick(point_err), "rotation": pick(rot_err),
            "betas": betas_err, "score": score, "best": best}


def _lr(step: int, cfg: TrainConfig) -> float:
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    t = (step - cfg.warmup) / max(cfg.steps - cfg.warmup, 1)
    return cfg.lr_final + 0.5 * (cfg.lr - cfg.lr_final) * (1 + math.cos(math.pi * t))


def evaluate(net: LifterNet, batches: list, posed: Posed) -> dict:
    """Held-out figures on fixed batches: PA-MPJPE (mm, 14 joints) of the most likely and of
    the better hypothesis, pelvis-aligned MPJPE, flip rate of the most likely."""
    from mfpm_ros.bench import metrics as M
    net.eval()
    top, oracle, pelvis, flips = [], [], [], []
    with torch.no_grad():
        for b in batches:
            t = b.tensors()
            keep = t["valid"] > 0
            pred = net(t["features"][keep])
            B, H = pred["orient"].shape[:2]
            pts = posed.points(pred["orient"].reshape(B * H, 3, 3),
                               pred["pose"].reshape(B * H, 23, 3, 3),
                               pred["betas"].repeat_interleave(H, 0)).view(B, H, -1, 3)
            j25 = (posed.body25 @ pts).double().numpy()                             # (B,H,25,3)
            gt = (posed.body25 @ t["points"][keep]).double().numpy()
            pa = np.stack([M.pa_mpjpe(j25[:, h], gt) for h in range(H)], 1)
            first = pred["logits"].argmax(1).numpy()
            rows = np.arange(B)
            top.append(pa[rows, first])
            oracle.append(pa.min(1))
            pelvis.append(M.mpjpe_pelvis(j25[rows, first], gt))
            flips.append(M.is_flip(j25[rows, first], gt))
    net.train()
    cat = np.concatenate
    return {"pa_mpjpe_mm": float(cat(top).mean()), "pa_mpjpe_best_of_h_mm": float(cat(oracle).mean()),
            "mpjpe_pelvis_mm": float(cat(pelvis).mean()), "flip_rate": float(cat(flips).mean()),
            "samples": int(sum(len(x) for x in top))}


def train(train_bank: PoseBank, test_bank: PoseBank, cfg: TrainConfig = TrainConfig(),
          net_config: NetConfig = NetConfig(), sample: SampleConfig = SampleConfig(),
          model_path=None, log=print) -> tuple[LifterNet, dict]:
    """Train; returns the network and the metadata the weights file carries."""
    torch.set_num_threads(1)
    torch.manual_seed(cfg.seed)
    model = load_body_model(model_path)
    posed = Posed(model)
    net = LifterNet(net_config)
    optimiser = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    loader = torch.utils.data.DataLoader(
        _Batches(train_bank, model_path, sample, cfg.seed, cfg.batch, cfg.steps),
        batch_size=None, shuffle=False, num_workers=cfg.workers,
        prefetch_factor=4 if cfg.workers else None, persistent_workers=False)
    held_gen = SampleGenerator(test_bank, model, sample, seed=cfg.seed + 7919)
    held = [held_gen.batch(i, 256) for i in range(max(1, cfg.eval_samples // 256))]
    log(f"lifter: {parameter_count(net):,} parameters; train {train_bank.summary()['frames']} "
        f"poses of subjects {train_bank.summary()['subjects']}, held out "
        f"{test_bank.summary()['frames']} poses of subjects {test_bank.summary()['subjects']}; "
        f"{cfg.steps} steps of {cfg.batch}")
    curve: list[dict] = []
    running: dict[str, float] = {}
    started = time.perf_counter()
    net.train()
    for step, batch in enumerate(loader):
        for group in optimiser.param_groups:
            group["lr"] = _lr(step, cfg)
        keep = batch["valid"] > 0
        batch = {k: v[keep] for k, v in batch.items()}
        terms = loss_terms(net(batch["features"]), batch, posed, cfg)
        loss = terms["total"].mean()
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        for k in ("total", "points", "rotation", "betas", "score"):
            v = float(terms[k].detach().mean())
            running[k] = v if k not in running else 0.98 * running[k] + 0.02 * v
        last = step + 1 == cfg.steps
        if (step + 1) % cfg.eval_every == 0 or last:
            figures = evaluate(net, held, posed)
            entry = {"step": step + 1, "seconds": round(time.perf_counter() - started, 1),
                     "lr": _lr(step, cfg), **{f"train_{k}": round(v, 5) for k, v in running.items()},
                     **{f"held_out_{k}": (round(v, 2) if isinstance(v, float) else v)
                        for k, v in figures.items()}}
            curve.append(entry)
            log(f"step {step + 1:6d}  {entry['seconds']:7.0f} s  loss {running['total']:.4f}  "
                f"joints {1000 * running['points']:.1f} mm  rot {running['rotation']:.4f}  "
                f"held-out PA-MPJPE {figures['pa_mpjpe_mm']:.1f} mm (best of 2 "
                f"{figures['pa_mpjpe_best_of_h_mm']:.1f}), flips {100 * figures['flip_rate']:.1f} %")
    net.eval()
    meta = {"training": cfg.to_dict(), "network": net_config.to_dict(), "samples": _jsonable(sample.to_dict()),
            "parameters": parameter_count(net), "train_data": train_bank.summary(),
            "held_out_data": test_bank.summary(), "held_out": curve[-1] if curve else {},
            "curve": curve, "body_model": getattr(model, "name", "?"),
            "torch": torch.__version__, "seconds": round(time.perf_counter() - started, 1)}
    return net, meta


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def plot_curve(curve: list[dict], path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    steps = [c["step"] for c in curve]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    axes[0].plot(steps, [c["train_total"] for c in curve], label="loss (train, running)")
    axes[0].plot(steps, [10 * c["train_points"] for c in curve], label="10 x joint error m (train)")
    axes[0].set_xlabel("step"); axes[0].set_yscale("log"); axes[0].legend(); axes[0].grid(alpha=0.3)
    axes[1].plot(steps, [c["held_out_pa_mpjpe_mm"] for c in curve], label="most likely hypothesis")
    axes[1].plot(steps, [c["held_out_pa_mpjpe_best_of_h_mm"] for c in curve], label="better of two")
    axes[1].set_xlabel("step"); axes[1].set_ylabel("held-out PA-MPJPE mm"); axes[1].legend()
    axes[1].grid(alpha=0.3)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def load_banks(data: str, corpus=None) -> tuple[PoseBank, PoseBank]:
    """(train, test) pose banks: ``mocap`` = the retargeted CMU corpus (``corpus``: its path,
    default ``out/mocap/cmu_retargeted.npz``) split by subject, ``synthetic`` = the benchmark's
    actions (variations 0-23 train, 100-107 test)."""
    from .data import mocap_bank, synthetic_bank
    if data == "synthetic":
        return synthetic_bank(range(24)), synthetic_bank(range(100, 108))
    from mfpm_ros.mocap.dataset import load_corpus
    arrays = load_corpus(corpus)
    return mocap_bank("train", arrays), mocap_bank("test", arrays)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mfpm_ros.lifter.training.train",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--data", choices=("mocap", "synthetic"), default="mocap")
    p.add_argument("--corpus", default=None,
                   help="retargeted CMU corpus (default out/mocap/cmu_retargeted.npz)")
    p.add_argument("--steps", type=int, default=TrainConfig.steps)
    p.add_argument("--batch", type=int, default=TrainConfig.batch)
    p.add_argument("--seed", type=int, default=TrainConfig.seed)
    p.add_argument("--eval-every", type=int, default=TrainConfig.eval_every)
    p.add_argument("--workers", type=int, default=TrainConfig.workers)
    p.add_argument("--width", type=int, default=NetConfig.width)
    p.add_argument("--blocks", type=int, default=NetConfig.blocks)
    p.add_argument("--hypotheses", type=int, default=NetConfig.hypotheses)
    p.add_argument("--model", default=None, help="body model file (default: the open model)")
    p.add_argument("--out", default=str(default_weights_path()))
    p.add_argument("--png", default="docs/lifter/training.png")
    args = p.parse_args(argv)
    cfg = TrainConfig(steps=args.steps, batch=args.batch, seed=args.seed,
                      eval_every=args.eval_every, workers=args.workers)
    net_cfg = NetConfig(width=args.width, blocks=args.blocks, hypotheses=args.hypotheses)
    try:
        train_bank, test_bank = load_banks(args.data, args.corpus)
    except FileNotFoundError as e:
        print(f"lifter training: {e}", file=sys.stderr)
        return 1
    net, meta = train(train_bank, test_bank, cfg, net_cfg, model_path=args.model,
                      log=lambda s: print(s, flush=True))
    meta["command"] = " ".join(["python -m mfpm_ros.lifter.training.train"] + list(
        sys.argv[1:] if argv is None else argv))
    meta["load_average_at_end"] = [round(x, 2) for x in os.getloadavg()]
    save_weights(args.out, net, meta)
    if args.png:
        plot_curve(meta["curve"], Path(args.png),
                   f"lifter on {meta['train_data']['source']}: {meta['parameters']:,} parameters")
    held = meta["held_out"]
    print(f"wrote {args.out} ({meta['seconds']:.0f} s); held-out PA-MPJPE "
          f"{held.get('held_out_pa_mpjpe_mm')} mm, flips {held.get('held_out_flip_rate')}"
          + (f"; curve {args.png}" if args.png else ""))
    print(json.dumps({k: held.get(k) for k in held if k.startswith("held_out")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
