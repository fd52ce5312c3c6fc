"""Ground-truth bodies of the benchmark's ``proportions`` setting, made by Anny itself.

People far from the adult mean, produced from Anny's own parameters, not from the fitted model's
shape space (which contains none of them exactly):

* ``child``: Anny's phenotype sampler at ages 3.5-13, chosen so that their heights spread evenly
  over 1.0-1.5 m;
* ``narrow_shoulders`` / ``wide_shoulders``: random adults (18-65) whose shoulder width (the
  distance of the shoulder joints) relative to their height is 0.75 / 1.25 x the mean adult's,
  set with Anny's local changes ``torso-scale-horiz`` and ``measure-shoulder-dist`` (MakeHuman's
  torso-width and shoulder-distance targets, at one shared value);
* ``short_torso`` / ``long_torso``: random adults whose torso (mid-shoulders to mid-hips)
  relative to their height is 0.85 / 1.15 x the mean adult's, with ``measure-napetowaist-dist``
  and ``measure-waisttohip-dist``.

Each body is Anny's rest shape re-posed to the open model's T-pose on the open model's vertex
set (``open_model_build.OpenRig``), so that the open model's joint regressor (the mean of each
joint's helper cube) gives Anny's own joints, its landmarks sit on the body's own surface and its
skinning poses it as Anny's skinning would.

Generating them needs ``anny`` (a build and test dependency, not a runtime one) and its model
with these local changes (built once, about a minute, then read from its cache); after that the
40 bodies take a few seconds. They are cached in ``.cache/bench_bodies/proportions.npz``
(``make bench-bodies``; ``MFPM_BENCH_BODIES`` names another file), tied to the open model file
they were made for: a rebuilt model makes the benchmark regenerate them.
"""
from __future__ import annotations

import hashlib
import os
import sys
import tempfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

GROUPS = ("child", "narrow_shoulders", "wide_shoulders", "short_torso", "long_torso")
BODIES_PER_GROUP = 8
CHILD_HEIGHTS_M = (1.0, 1.5)
CHILD_AGES = (3.5, 13.0)
SHOULDER_FACTORS = {"narrow_shoulders": 0.75, "wide_shoulders": 1.25}
TORSO_FACTORS = {"short_torso": 0.85, "long_torso": 1.15}
# Anny local changes (positive labels; a negative value applies the "-decr" target).
SHOULDER_CHANGES = ("torso-scale-horiz-incr", "measure-shoulder-dist-incr")
TORSO_CHANGES = ("measure-napetowaist-dist-incr", "measure-waisttohip-dist-incr")
LOCAL_CHANGES = SHOULDER_CHANGES + TORSO_CHANGES
SEED = 17
FORMAT = 1   # bump when the bodies change for the same model file

REPO = Path(__file__).resolve().parents[3]
DEFAULT_CACHE = REPO / ".cache" / "bench_bodies" / "proportions.npz"
# SMPL joint indices of the measures (SMPL_JOINT_NAMES order)
_L_HIP, _R_HIP, _L_SHOULDER, _R_SHOULDER = 1, 2, 16, 17


@dataclass(frozen=True, eq=False)
class ProportionsBodies:
    """The cached bodies; index k belongs to ``group[k]`` (groups interleaved: k % 5)."""
    vertices: np.ndarray       # (N, V, 3) T-posed rest vertices, the open model's vertex set
    betas: np.ndarray          # (N, NB) least-squares betas of each body on the open model
    group: np.ndarray          # (N,) str, one of GROUPS
    age: np.ndarray            # (N,) years
    height: np.ndarray         # (N,) m, standing (T-pose, top of head to sole)
    shoulder_factor: np.ndarray  # (N,) shoulder width / height, relative to the mean adult's
    torso_factor: np.ndarray     # (N,) torso length / height, relative to the mean adult's

    def __len__(self) -> int:
        return len(self.group)

    def model_for(self, model, k: int):
        """The open model with body k as its rest shape at ``self.betas[k]``: its template is
        the body minus the shape directions' part, so posing it with those betas gives
        exactly the body (and the betas are the body's best approximation in the model)."""
        import dataclasses

        import torch
        v = self.vertices[k].astype(np.float64)
        sd = model.shapedirs.detach().double().cpu().numpy()
        template = v - np.einsum("vin,n->vi", sd, self.betas[k])
        return dataclasses.replace(model, v_template=torch.as_tensor(
            template, dtype=model.v_template.dtype, device=model.v_template.device))


def measures(vertices: np.ndarray, n_skin: int) -> np.ndarray:
    """(n, 3) = height, shoulder width, torso length (m) of T-posed bodies (n, V, 3) on the open
    model's vertex set (skin first, then 8 helper-cube vertices per SMPL joint)."""
    joints = vertices[:, n_skin:].reshape(len(vertices), 24, 8, 3).mean(axis=2)
    height = vertices[:, :n_skin, 1].max(axis=1) - vertices[:, :n_skin, 1].min(axis=1)
    shoulders = np.linalg.norm(joints[:, _L_SHOULDER] - joints[:, _R_SHOULDER], axis=-1)
    mid_sh = 0.5 * (joints[:, _L_SHOULDER] + joints[:, _R_SHOULDER])
    mid_hip = 0.5 * (joints[:, _L_HIP] + joints[:, _R_HIP])
    return np.stack([height, shoulders, np.linalg.norm(mid_sh - mid_hip, axis=-1)], axis=1)


def _model_digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def _use_repository_anny_cache() -> None:
    """Anny's model cache in the repository (as the tests and `make open-model` use it) unless
    ANNY_CACHE_DIR says otherwise."""
    if "ANNY_CACHE_DIR" not in os.environ:
        import anny.paths
        anny.paths.set_anny_cache_path(REPO / ".cache" / "anny")


def generate(log=print) -> ProportionsBodies:
    """Make the bodies (deterministic; see the module docstring)."""
    import torch

    from mfpm_ros.model import open_model_build as ob
    from mfpm_ros.model.body_model import load_body_model

    _use_repository_anny_cache()
    anny = ob.load_anny_model(LOCAL_CHANGES)
    log("mfpm_bench: making the proportions bodies with Anny")
    ages, coefficients, adults = ob.population_sample(anny)
    rig = ob.open_rig(anny, coefficients[adults].mean(axis=0))
    open_model = load_body_model(dtype=torch.float64)
    if open_model.num_vertices != len(rig.keep):
        raise RuntimeError("the open model file does not match this Anny version's vertex set")
    n_skin = rig.n_skin
    mean = measures(open_model.v_template.numpy()[None], n_skin)[0]
    mean_shoulder, mean_torso = mean[1] / mean[0], mean[2] / mean[0]
    labels = list(anny.local_change_labels)
    columns = {name: labels.index(name) for name in LOCAL_CHANGES}
    rng = np.random.default_rng(SEED)

    def bodies(phenotypes, local):
        c = ob.phenotype_coefficients(anny, phenotypes, torch.as_tensor(local)).numpy()
        return rig.tposed(anny, c)

    def with_local(phenotypes, names, ratio, target):
        """Bodies whose measure ratio(vertices) hits target (n,), solving the shared value of
        the local changes ``names`` by bisection (the measures grow monotonically with it)."""
        n = phenotypes.shape[0]
        lo, hi = np.full(n, -3.0), np.full(n, 3.0)
        local = np.zeros((n, len(labels)))
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            for name in names:
                local[:, columns[name]] = mid
            too_big = ratio(measures(bodies(phenotypes, local), n_skin)) > target
            hi, lo = np.where(too_big, mid, hi), np.where(too_big, lo, mid)
        for name in names:
            local[:, columns[name]] = 0.5 * (lo + hi)
        return bodies(phenotypes, local), local

    out = {g: None for g in GROUPS}
    # children: 200 candidates, the nearest to each of 8 evenly spread heights
    cand_ages = rng.uniform(*CHILD_AGES, 200)
    cand = ob.sample_phenotypes(anny, cand_ages, SEED)
    cand_v = bodies(cand, np.zeros((len(cand_ages), len(labels))))
    cand_h = measures(cand_v, n_skin)[:, 0]
    lo, hi = CHILD_HEIGHTS_M
    chosen = []
    for h in lo + (np.arange(BODIES_PER_GROUP) + 0.5) / BODIES_PER_GROUP * (hi - lo):
        order = np.argsort(np.abs(cand_h - h))
        chosen.append(next(int(i) for i in order if int(i) not in chosen))
    out["child"] = (cand_v[chosen], cand_ages[chosen])
    # adults: their proportions set by the local changes
    for g, factor in (*SHOULDER_FACTORS.items(), *TORSO_FACTORS.items()):
        age = rng.uniform(18.0, 65.0, BODIES_PER_GROUP)
        phen = ob.sample_phenotypes(anny, age, SEED + 1 + GROUPS.index(g))
        if g in SHOULDER_FACTORS:
            v, _ = with_local(phen, SHOULDER_CHANGES, lambda m: m[:, 1] / m[:, 0],
                              np.full(len(age), factor * mean_shoulder))
        else:
            v, _ = with_local(phen, TORSO_CHANGES, lambda m: m[:, 2] / m[:, 0],
                              np.full(len(age), factor * mean_torso))
        out[g] = (v, age)
    # interleave the groups: body k is of group k % 5
    verts, group, age = [], [], []
    for i in range(BODIES_PER_GROUP):
        for g in GROUPS:
            verts.append(out[g][0][i])
            group.append(g)
            age.append(out[g][1][i])
    verts = np.stack(verts)
    m = measures(verts, n_skin)
    sd = open_model.shapedirs.numpy()[:n_skin].reshape(-1, open_model.num_betas)
    offsets = (verts[:, :n_skin] - open_model.v_template.numpy()[None, :n_skin]).reshape(len(verts), -1)
    betas = np.linalg.lstsq(sd, offsets.T, rcond=None)[0].T
    return ProportionsBodies(verts.astype(np.float32), betas, np.array(group), np.array(age),
                             m[:, 0], m[:, 1] / m[:, 0] / mean_shoulder,
                             m[:, 2] / m[:, 0] / mean_torso)


def cache_path() -> Path:
    return Path(os.environ.get("MFPM_BENCH_BODIES", DEFAULT_CACHE))


def _key() -> str:
    from mfpm_ros.model.body_model import open_model_path
    return f"format {FORMAT}, open model {_model_digest(open_model_path())}"


def save(bodies: ProportionsBodies, path: Path) -> None:
    """Write atomically (a benchmark started beside never reads half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz")
    os.close(fd)
    arrays = {f: getattr(bodies, f) for f in bodies.__dataclass_fields__}
    np.savez_compressed(tmp, key=np.array(_key()), **arrays)
    os.replace(tmp, path)


@lru_cache(maxsize=2)
def load(path: str | None = None, make: bool = True) -> ProportionsBodies:
    """The bodies from the cache; made (and cached) when the file is missing or was made for
    another open model file and ``make`` is true."""
    where = Path(path) if path else cache_path()
    if where.exists():
        with np.load(where, allow_pickle=False) as f:
            if str(f["key"]) == _key():
                return ProportionsBodies(**{k: f[k] for k in ProportionsBodies.__dataclass_fields__})
    if not make:
        raise FileNotFoundError(f"{where}: no proportions bodies for this open model "
                                "(run `make bench-bodies`)")
    bodies = generate(log=lambda msg: print(msg, file=sys.stderr, flush=True))
    save(bodies, where)
    return bodies


def main(argv=None) -> int:
    import argparse
    parser = argparse.ArgumentParser(description="make the proportions setting's bodies")
    parser.add_argument("-o", "--output", type=Path, default=None,
                        help=f"npz to write (default {DEFAULT_CACHE}, or MFPM_BENCH_BODIES)")
    args = parser.parse_args(argv)
    where = args.output or cache_path()
    bodies = generate(log=lambda msg: print(msg, file=sys.stderr))
    save(bodies, where)
    for g in GROUPS:
        sel = bodies.group == g
        print(f"{g}: {sel.sum()} bodies, height {bodies.height[sel].min():.2f}-"
              f"{bodies.height[sel].max():.2f} m, shoulders x{bodies.shoulder_factor[sel].mean():.2f}, "
              f"torso x{bodies.torso_factor[sel].mean():.2f} (of the mean adult's, per height)",
              file=sys.stderr)
    print(f"wrote {where}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
