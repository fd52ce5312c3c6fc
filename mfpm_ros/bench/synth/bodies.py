"""The bodies of the synthetic people: the default model, keypoint regressors, and the
perturbed bodies of the ``mismatch`` setting that the fitted model cannot represent."""
from __future__ import annotations

import dataclasses
from functools import lru_cache
from typing import Sequence

import numpy as np

from mfpm_ros.model.population import ADULT_AGES

from .config import MismatchConfig, SynthConfig


@lru_cache(maxsize=4)
def _default_model():
    import torch
    from mfpm_ros.model.body_model import load_body_model
    return load_body_model(None, num_betas=10, dtype=torch.float64)


def _regressor(model, layout: str) -> np.ndarray:
    from mfpm_ros.model.keypoints import keypoint_regressor
    return keypoint_regressor(model, layout).double().cpu().numpy()


def _layout_names(layout: str) -> tuple[str, ...]:
    from mfpm_ros.model.keypoints import LAYOUTS
    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout '{layout}'; choose from {', '.join(LAYOUTS)}")
    return tuple(LAYOUTS[layout])


def _dominant_joint_of_landmarks(model, names: Sequence[str]) -> np.ndarray:
    """For each landmark, the joint that moves it most (largest blended skinning weight). (L,)"""
    w = model.lbs_weights.double().cpu().numpy()
    out = []
    for n in names:
        vid, vw = model.landmarks[n]
        out.append(int(np.argmax((np.asarray(vw)[:, None] * w[np.asarray(vid)]).sum(0))))
    return np.array(out, dtype=np.int64)


def random_adult_betas(model, rng: np.random.Generator, cfg: SynthConfig) -> np.ndarray:
    """(NB,) betas of one random adult. The open model's betas span all ages, so adults come
    from its population's adult age bands (18-65); a file without a population (SMPL) has
    unit-variance adult betas: N(0, shape_sd). Either way clipped at shape_clip sd."""
    pop = model.shape_population
    if pop is None:
        return np.clip(rng.normal(0.0, cfg.shape_sd, model.num_betas), -cfg.shape_clip,
                       cfg.shape_clip)
    return pop.sample(rng, 1, ages=ADULT_AGES, clip_sd=cfg.shape_clip, spread=cfg.shape_sd)[0]


def _perturbed_model(model, rng: np.random.Generator, mcfg: MismatchConfig, betas: np.ndarray):
    """A body the model's 10 shape components cannot express: bone-length changes (vertices
    follow their joints through the skinning weights) plus a smooth random displacement field.
    Returns a BodyModel with a new v_template (same J_regressor: the joints follow the mesh)."""
    import torch
    v = model.v_template.double().cpu().numpy()
    sd = model.shapedirs.double().cpu().numpy()
    shaped = v + np.einsum("vcb,b->vc", sd, betas)
    jr = model.J_regressor.double().cpu().numpy()
    J = jr @ shaped                                      # (24,3) rest joints of this shape
    parents = model.parents.cpu().numpy()
    w = model.lbs_weights.double().cpu().numpy()
    scale = np.clip(rng.normal(1.0, mcfg.bone_scale_sd, 24), 0.9, 1.1)
    delta = np.zeros((24, 3))
    for j in range(1, 24):                               # parents precede children in SMPL
        p = parents[j]
        delta[j] = delta[p] + (scale[j] - 1.0) * (J[j] - J[p])
    disp = w @ delta
    # Smooth displacement: a few random plane waves over the rest body (wavelength 0.3-1 m).
    k = rng.normal(size=(6, 3))
    k *= (2 * np.pi / rng.uniform(0.3, 1.0, (6, 1))) / np.linalg.norm(k, axis=1, keepdims=True)
    amp = rng.normal(0.0, mcfg.vertex_offset_m / np.sqrt(6), (6, 3))
    ph = rng.uniform(0, 2 * np.pi, 6)
    disp += np.sin(shaped @ k.T + ph) @ amp
    new_v = torch.as_tensor(v + disp, dtype=model.v_template.dtype)
    return dataclasses.replace(model, v_template=new_v)
