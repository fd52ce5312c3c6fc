"""Build the open body model (`mfpm_ros/data/open_body_neutral.npz`) from the `anny` package.

The result is a gender-neutral body of all ages from 4 to 90 (its rest shape an average adult) in
SMPL's exact format (array names, joint order, kinematic tree, rest pose and axes), so that a pose
vector means the same thing on it as on SMPL, and so that `smplx.SMPL` can run it through a
`data_struct`. Only this build step needs `anny`; the file itself
loads with numpy alone.

How it is derived (see also `mfpm_ros/data/NOTICE`):

* Anny (NAVER LABS, Apache-2.0; MakeHuman data, CC0) with its `game_engine` rig. That rig maps
  one-to-one onto the 24 SMPL joints with matching parents (`SMPL_BONES` below); its `Root` bone
  (on the floor, no skinning weight) merges into the pelvis and the finger bones into SMPL's
  `*_hand` joints, whose joint is the middle finger's knuckle (head of `middle_01_*`). Skinning
  weights are summed per SMPL joint.
* Anny's rig heads are centroids of MakeHuman helper "joint cube" vertices. Those cube vertices
  are kept as face-less vertices after the skin vertices (`surface_vertex_count`), each skinned
  rigidly to the joint it defines, and `J_regressor` averages them: it reproduces Anny's bone heads
  exactly for any shape, which no regressor over skin vertices does.
* Anny's rest pose is an A-pose. With Anny's `local-ref` pose parameterisation a bone's world
  rotation is the product of its ancestors' deltas in world axes and rotations happen about the
  bone heads, i.e. Anny *is* SMPL-style linear blend skinning around its A-pose rest. A fixed set
  of rotations (upper arms horizontal, elbows straight, hands straight with the palms down) takes
  it to SMPL's T-pose; the template and every shape blendshape are re-posed with that same linear
  map and baked, so for any shape, the open model posed with theta equals Anny posed with the
  A-to-T rotations composed with theta (up to the blend of skinning transforms near joints).
* Axes: Anny works in Blender's z-up frame facing -y; SMPL is y-up facing +z with the body's left
  at +x. `ANNY_TO_SMPL` (x, y, z) -> (x, z, -y) converts (it is MakeHuman's own OBJ frame).
* Shape: Anny's phenotype space over a population of all ages from 4 to 90 (`POPULATION_AGES`:
  the age structure of the EU-27 on 1 January 2023, so children and teenagers are about 15 % of
  it and people over 65 about 22 %), phenotypes drawn for each age with Anny's
  `SimpleShapeDistribution` (calibrated on WHO height-for-age data), reduced by PCA of the
  T-posed skin vertices to `NUM_BETAS` components, each with unit variance over the population.
  beta = 0 is moved to the mean adult (18-65), so the rest model and the fitter's start are an
  average adult as before; children lie a few units along the first components. Every
  component is a combination of Anny blendshape coefficients, so the helper vertices (and hence
  the joints) follow exactly (`shape_basis`). With children in the space 10 components keep
  sampled adults at 1.2 mm mean vertex error (0.86 mm in the adult-only space this replaces)
  and bring children from 8.7 mm to 2.3 mm.
* Shape prior: the population's distribution over the betas, one Gaussian per age band
  (`PRIOR_AGE_BANDS`) weighted by its share of the population, stored with the model
  (`mfpm_ros.model.population`); the fitter's shape term is its negative log-density.
* Surface: the eyeballs, eye and mouth cavities and tongue are removed with Anny's face
  segmentation labels; faces are Anny's triangulation. Anny has no pose correctives, so no
  `posedirs` is stored (loaders supply zeros).
* Display mesh: `display_faces`, a quadric decimation of the skin to DISPLAY_FACES faces
  (fast-simplification, build time only) whose vertices are kept where they are, so it is a
  subset of the model's own vertices and skins exactly like them: the node's mesh markers, a
  third of the bytes and of the skinning (`mesh_resolution`).
* Landmarks (keypoints that are not joints): nose, eyes and ears are small non-negative blends of
  skin vertices fitted to Anny's own COCO keypoint regressor over many shapes of all ages (the eye
  regressor mostly weights the removed eyeballs; the fit moves it onto the surrounding eyelids).
  Toes and heels are picked on the foot surface (`_foot_landmarks`).

Run `python -m mfpm_ros.model.open_model_build` (`--check` rebuilds into a temporary file and compares
with the committed one). The first Anny construction takes about a minute and is cached in
`ANNY_CACHE_DIR` (Anny's default cache when unset).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mfpm_ros import DATA_DIR

from .population import ADULT_AGES, ShapePopulation
from .skeleton import SMPL_JOINT_NAMES, SMPL_PARENTS

DEFAULT_OUTPUT = DATA_DIR / "open_body_neutral.npz"
MODEL_NAME = "open_body_neutral"
VERSION = "2.0.0"
LICENCE = (
    "Derived from Anny 0.6.2 (NAVER LABS, Apache-2.0) and MakeHuman data (CC0); "
    "see mfpm_ros/data/NOTICE"
)

# The game_engine bone whose head is each SMPL joint (same order as SMPL_JOINT_NAMES).
SMPL_BONES = (
    "pelvis", "thigh_l", "thigh_r", "spine_01", "calf_l", "calf_r", "spine_02", "foot_l",
    "foot_r", "spine_03", "ball_l", "ball_r", "neck_01", "clavicle_l", "clavicle_r", "head",
    "upperarm_l", "upperarm_r", "lowerarm_l", "lowerarm_r", "hand_l", "hand_r",
    "middle_01_l", "middle_01_r",
)
FINGER_PREFIXES = ("thumb_", "index_", "middle_", "ring_", "pinky_")
LANDMARK_NAMES = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_big_toe", "left_small_toe", "left_heel",
    "right_big_toe", "right_small_toe", "right_heel",
)
# Faces removed from the skin (Anny's face segmentation labels).
REMOVED_SEGMENTS = (
    "eye_cavity.L", "eye_cavity.R", "mouth_cavity", "eye_front.L", "eye_back.L",
    "eye_front.R", "eye_back.R", "tongue",
)
# Blender z-up facing -y  ->  SMPL y-up facing +z (a proper rotation, det = +1).
ANNY_TO_SMPL = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

NUM_BETAS = 10
NUM_SHAPE_SAMPLES = 8000
# The population the shape space and its prior describe: ages 4-90 with the age structure of the
# EU-27 on 1 January 2023 (Eurostat, "Population structure and ageing": 14.8 % aged 0-14, 63.8 %
# 15-64, 21.3 % 65 and over), uniform within each group; (from, to, % of the population per
# year of age). A robot in homes, schools and hospitals meets all of them; 4 is about where
# children walk and stand like the benchmark's actions, 90 where Anny's age sampler ends.
POPULATION_AGES = ((4.0, 15.0, 14.8 / 15), (15.0, 65.0, 63.8 / 50), (65.0, 90.0, 21.3 / 25))
ADULT_AGE_RANGE = ADULT_AGES  # beta = 0 is the mean of these adults (morphological age, years)
# Age bands of the shape prior's Gaussians: two years wide while children grow, wider after.
PRIOR_AGE_BANDS = (4.0, 6.0, 8.0, 10.0, 12.0, 14.0, 16.0, 18.0, 30.0, 45.0, 65.0, 90.0)
SEED = 20251213
LANDMARK_MAX_VERTICES = 8  # N of landmark_vertex_ids (L, N)
LANDMARK_FIT_SHAPES = 200  # population shapes the landmark blends are fitted over
LANDMARK_CANDIDATES = 32  # nearest skin vertices a regressor landmark may blend


# ----------------------------------------------------------------------------------------------
# Anny access
# ----------------------------------------------------------------------------------------------


def load_anny_model(local_changes: tuple[str, ...] = ()):
    """The Anny model the open model derives from: game_engine rig, full MakeHuman vertex set
    (`anny-full` keeps the face-less helper vertices, so model vertex i is base-mesh vertex i),
    float64, dense LBS (deterministic on CPU). Cached in ANNY_CACHE_DIR after the first call.
    ``local_changes``: Anny local-change labels (e.g. ``"measure-shoulder-dist-incr"``) to
    include as extra blendshapes after the phenotype ones (the open model uses none; the
    benchmark's bodies of unusual proportions use a few); each variant is cached separately."""
    import anny
    import torch

    model = anny.Anny(
        rig="game_engine", topology="anny-full", skinning_method="lbs",
        local_changes=list(local_changes) if local_changes else "none",
    ).to(torch.float64)
    n = model.template_vertices.shape[0]
    # The helper-vertex and keypoint indices below are base-mesh indices.
    assert torch.equal(model.base_mesh_vertex_indices, torch.arange(n)), "expected full topology"
    return model


def anny_bone_to_smpl(label: str) -> int:
    """SMPL joint index a game_engine bone's skinning weights go to."""
    if label == "Root":
        return 0  # the floor-level root carries no weight; SMPL's root is the pelvis
    side = label[-1]
    if label.startswith(FINGER_PREFIXES):
        return SMPL_JOINT_NAMES.index("left_hand" if side == "l" else "right_hand")
    return SMPL_BONES.index(label)


def population_ages(n: int, groups=POPULATION_AGES) -> np.ndarray:
    """(n,) ages (years) following the piecewise-uniform age density ``groups`` ((from, to,
    density) rows) exactly: its quantiles at (i + 0.5) / n, youngest first."""
    lo = np.array([g[0] for g in groups])
    hi = np.array([g[1] for g in groups])
    mass = (hi - lo) * np.array([g[2] for g in groups])
    cdf = np.concatenate([[0.0], np.cumsum(mass) / mass.sum()])
    u = (np.arange(n) + 0.5) / n
    group = np.searchsorted(cdf, u, side="right") - 1
    return lo[group] + (u - cdf[group]) / (cdf[group + 1] - cdf[group]) * (hi - lo)[group]


class _GivenAges:
    """Stands in for the age distribution SimpleShapeDistribution draws from: it returns the
    ages it was given, so the caller sets the age mix."""

    def __init__(self, ages):
        self.ages = ages

    def sample(self, shape):
        return self.ages


def sample_phenotypes(model, ages: np.ndarray, seed: int):
    """(n, P) phenotype parameters (model.phenotype_labels order) of people of morphological
    ages ``ages`` (n,) years; gender, height, weight, muscle and proportions drawn by Anny's
    SimpleShapeDistribution for each age. Uses its own RNG state so the sample is reproducible
    and the caller's RNG is left alone."""
    import torch
    from anny.shape_distribution import SimpleShapeDistribution

    ages = torch.as_tensor(np.asarray(ages, dtype=np.float64), dtype=model.dtype)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        dist = SimpleShapeDistribution(model, morphological_age_distribution=_GivenAges(ages))
        _, kwargs = dist.sample(len(ages))
    return torch.stack([kwargs[label] for label in model.phenotype_labels], dim=1)


def sample_adult_phenotypes(model, n: int, seed: int):
    """(n, P) phenotypes of adults, morphological age uniform in ADULT_AGE_RANGE."""
    ages = np.random.default_rng(seed).uniform(*ADULT_AGE_RANGE, n)
    return sample_phenotypes(model, ages, seed)


def phenotype_coefficients(model, phenotypes, local_changes=None):
    """(n, K) Anny blendshape coefficients of (n, P) phenotypes, exactly as Anny's forward
    computes them: no facial actions, and the model's local changes (`model.local_change_labels`,
    values (n, L)) at ``local_changes`` (None: all zero)."""
    import torch

    n = phenotypes.shape[0]
    if local_changes is None:
        local_changes = torch.zeros((n, len(model.local_change_labels)), dtype=model.dtype)
    empty = torch.zeros((n, 0), dtype=model.dtype)
    return model._get_phenotype_blendshape_coefficients(phenotypes, local_changes, empty)


def population_sample(model, n: int = NUM_SHAPE_SAMPLES, seed: int = SEED):
    """The population the shape space is made from: (ages (n,) years, youngest first,
    coefficients (n, K) of each person on ``model``, adults (n,) bool: aged ADULT_AGE_RANGE)."""
    ages = population_ages(n)
    coefficients = phenotype_coefficients(model, sample_phenotypes(model, ages, seed)).numpy()
    adults = (ages >= ADULT_AGE_RANGE[0]) & (ages < ADULT_AGE_RANGE[1])
    return ages, coefficients, adults


def helper_cubes(model) -> dict[str, np.ndarray]:
    """Base-mesh vertex indices (8,) of the joint cube defining each SMPL joint's bone head."""
    import anny.utils.obj_utils as obj_utils
    import torch
    from anny.paths import get_anny_root_dir

    root = get_anny_root_dir()
    with open(root / "data/mpfb2/rigs/standard/rig.game_engine.json") as f:
        rig = json.load(f)
    rig = rig.get("bones", rig)
    _, _, groups = obj_utils.load_obj_file(
        str(root / "data/mpfb2/3dobjs/base.obj"), dtype=torch.float64
    )
    cubes = {}
    for bone in SMPL_BONES:
        head = rig[bone]["head"]
        assert head["strategy"] == "CUBE", bone
        cubes[bone] = np.unique(groups[head["cube_name"]]["face_vertex_indices"].numpy())
    return cubes


# ----------------------------------------------------------------------------------------------
# Re-posing A -> T
# ----------------------------------------------------------------------------------------------


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3,3) smallest rotation taking direction a (3,) onto direction b (3,)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    if s < 1e-12:
        assert c > 0, "antiparallel directions"
        return np.eye(3)
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


def _frame(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3,3) orthonormal frame with columns a, b made orthogonal to a, and a x b."""
    x = a / np.linalg.norm(a)
    y = b - (b @ x) * x
    y = y / np.linalg.norm(y)
    return np.stack([x, y, np.cross(x, y)], axis=1)


def tpose_rotations(heads: np.ndarray, labels: list[str]) -> np.ndarray:
    """(24,3,3) world rotations (SMPL axes) that take Anny's A-pose to SMPL's T-pose.

    heads: (B,3) Anny bone heads in SMPL axes at the mean adult shape. Upper arm and forearm
    are turned onto the x axis (+x left, -x right) by the smallest rotations, which straightens
    the elbows and keeps the forearm's twist; the hand is turned so that wrist -> middle knuckle
    lies on the same axis and the pinky -> index knuckle direction points forward (+z): palms
    down, as in SMPL's T-pose. Legs, spine, neck, head and collars keep Anny's rest (already
    straight and upright).
    """
    at = {label: heads[i] for i, label in enumerate(labels)}
    A = np.tile(np.eye(3), (24, 1, 1))
    for side, sign in (("l", 1.0), ("r", -1.0)):
        prefix = "left_" if side == "l" else "right_"
        shoulder = SMPL_JOINT_NAMES.index(prefix + "shoulder")
        elbow = SMPL_JOINT_NAMES.index(prefix + "elbow")
        wrist = SMPL_JOINT_NAMES.index(prefix + "wrist")
        hand = SMPL_JOINT_NAMES.index(prefix + "hand")
        x = np.array([sign, 0.0, 0.0])
        A[shoulder] = _rotation_between(at[f"lowerarm_{side}"] - at[f"upperarm_{side}"], x)
        forearm = A[shoulder] @ (at[f"hand_{side}"] - at[f"lowerarm_{side}"])
        A[elbow] = _rotation_between(forearm, x) @ A[shoulder]
        along = A[elbow] @ (at[f"middle_01_{side}"] - at[f"hand_{side}"])
        across = A[elbow] @ (at[f"index_01_{side}"] - at[f"pinky_01_{side}"])
        target = _frame(x, np.array([0.0, 0.0, 1.0]))
        A[wrist] = target @ _frame(along, across).T @ A[elbow]
        A[hand] = A[wrist]
    return A


def bone_world_rotations(smpl_rotations: np.ndarray, labels: list[str]) -> np.ndarray:
    """(B,3,3) per-Anny-bone world rotations from (24,3,3) per-SMPL-joint ones (the Root bone
    stays unrotated: SMPL has nothing above the pelvis)."""
    R = np.stack([smpl_rotations[anny_bone_to_smpl(label)] for label in labels])
    R[labels.index("Root")] = np.eye(3)
    return R


def repose_points(points, heads, bone_weights, rotations, parents):
    """Linear blend skinning of rest points by given bone world rotations about the bone heads.

    points: (..., P, 3) rest points; heads: (..., B, 3) rest bone heads; bone_weights: (P, B);
    rotations: (B, 3, 3) world rotations; parents: (B,) parent indices (parent before child).
    Returns (..., P, 3). Linear in (points, heads) jointly, so it applies unchanged to blendshape
    deltas: the bone heads follow the forward kinematics w_b = w_p + A_p (h_b - h_p), w_root =
    h_root, and bone b moves a point x to A_b x + w_b - A_b h_b.
    """
    w = np.empty_like(heads)
    for b, p in enumerate(parents):
        if p < 0:
            w[..., b, :] = heads[..., b, :]
        else:
            w[..., b, :] = w[..., p, :] + (heads[..., b, :] - heads[..., p, :]) @ rotations[p].T
    t = w - np.einsum("bij,...bj->...bi", rotations, heads)  # (..., B, 3)
    # sum_b W_pb (A_b x + t_b) = (sum_b W_pb A_b) x + sum_b W_pb t_b: the blended rotation
    # (P, 3, 3) does not depend on the shape, which keeps memory at O(P) per shape.
    blended = np.einsum("pb,bij->pij", bone_weights, rotations)
    return (np.einsum("pij,...pj->...pi", blended, points)
            + np.einsum("pb,...bi->...pi", bone_weights, t))


@dataclass(frozen=True, eq=False)
class OpenRig:
    """How an Anny body becomes an open-model body: the vertex set (skin, then the helper joint
    cubes, one per SMPL joint), the skinning, and the fixed A-to-T re-posing. Holds for any
    Anny model of the same rig and topology (with or without local changes)."""
    labels: list            # (B,) Anny bone labels
    parents: list           # (B,) parent of each bone (parents first)
    skin: np.ndarray        # (n_skin,) base-mesh index of each skin vertex
    keep: np.ndarray        # (V',) base-mesh index of each open-model vertex
    faces: np.ndarray       # (F, 3) triangles over the open-model vertices
    bone_weights: np.ndarray  # (V', B) Anny's skinning (helper cubes rigid with their bone)
    weights: np.ndarray     # (V', 24) the same summed per SMPL joint
    tpose_rotations: np.ndarray  # (24, 3, 3) SMPL-axes world rotations of the A-to-T re-posing
    bone_rotations: np.ndarray   # (B, 3, 3) the same per Anny bone

    @property
    def n_skin(self) -> int:
        return len(self.skin)

    def tposed(self, model, coefficients: np.ndarray) -> np.ndarray:
        """(n, V', 3) open-model vertices (SMPL axes, T-pose) of the Anny bodies with blendshape
        coefficients (n, K) on ``model``: Anny's own rest shape, re-posed to the T-pose."""
        tv = _to_smpl_axes(model.template_vertices.numpy())
        bs = model.blendshapes.numpy()
        th = _to_smpl_axes(model.template_bone_heads.numpy())
        bh = model.bone_heads_blendshapes.numpy()
        rest = tv[self.keep][None] + _to_smpl_axes(
            np.einsum("nk,kvi->nvi", coefficients, bs[:, self.keep]))
        heads = th[None] + _to_smpl_axes(np.einsum("nk,kbi->nbi", coefficients, bh))
        return repose_points(rest, heads, self.bone_weights, self.bone_rotations, self.parents)


def open_rig(model, adult_mean_coefficients: np.ndarray) -> OpenRig:
    """The :class:`OpenRig` of an Anny model, with the A-to-T rotations fixed at the mean
    adult (Anny coefficients (K,))."""
    labels = list(model.bone_labels)
    parents = list(model.bone_parents)
    assert all(p < b for b, p in enumerate(parents)), "parents must precede children"
    # The rig must have SMPL's tree: each SMPL joint's bone hangs from its SMPL parent's bone.
    for j, bone in enumerate(SMPL_BONES):
        parent = labels[parents[labels.index(bone)]]
        assert parent == ("Root" if SMPL_PARENTS[j] < 0 else SMPL_BONES[SMPL_PARENTS[j]]), bone

    # --- vertex set: skin (faces kept) then the helper joint cubes, one per SMPL joint.
    faces_base = skin_faces(model)
    skin = np.unique(faces_base)
    cubes = helper_cubes(model)
    helpers = np.concatenate([cubes[b] for b in SMPL_BONES])
    keep = np.concatenate([skin, helpers])
    base_to_new = np.full(model.template_vertices.shape[0], -1)
    base_to_new[keep] = np.arange(len(keep))
    faces = base_to_new[faces_base]
    assert (faces >= 0).all()

    # --- skinning: Anny's weights on skin; helper cubes rigid with the bone they define.
    W_anny = dense_bone_weights(model)[keep]  # (V', B)
    n_skin = len(skin)
    W_anny[n_skin:] = 0.0
    for j, bone in enumerate(SMPL_BONES):
        rows = n_skin + 8 * j + np.arange(8)
        assert len(cubes[bone]) == 8
        W_anny[rows, labels.index(bone)] = 1.0
    to_smpl = np.zeros((len(labels), 24))
    to_smpl[np.arange(len(labels)), [anny_bone_to_smpl(b) for b in labels]] = 1.0

    # --- A -> T rotations, fixed once at the mean adult.
    th = _to_smpl_axes(model.template_bone_heads.numpy())
    bh = _to_smpl_axes(model.bone_heads_blendshapes.numpy())  # (K, B, 3)
    heads_mean = th + np.einsum("k,kbi->bi", adult_mean_coefficients, bh)
    A_smpl = tpose_rotations(heads_mean, labels)
    return OpenRig(labels, parents, skin, keep, faces, W_anny, W_anny @ to_smpl, A_smpl,
                   bone_world_rotations(A_smpl, labels))


# ----------------------------------------------------------------------------------------------
# The build
# ----------------------------------------------------------------------------------------------


def _to_smpl_axes(x: np.ndarray) -> np.ndarray:
    return x @ ANNY_TO_SMPL.T


def skin_faces(model) -> np.ndarray:
    """(F,3) base-mesh triangles of the body surface (cavities, eyeballs and tongue removed)."""
    from anny.face_segmentation import get_face_segmentation_mask

    removed = get_face_segmentation_mask(model, list(REMOVED_SEGMENTS)).numpy()
    return model.faces.numpy()[~removed]


def dense_bone_weights(model) -> np.ndarray:
    """(V,B) Anny skinning weights as a dense matrix."""
    V, B = model.template_vertices.shape[0], len(model.bone_labels)
    W = np.zeros((V, B))
    np.add.at(
        W,
        (np.arange(V)[:, None].repeat(model.vertex_bone_indices.shape[1], 1),
         model.vertex_bone_indices.numpy()),
        model.vertex_bone_weights.numpy(),
    )
    return W


def shape_basis(coefficients: np.ndarray, tposed_skin_blendshapes: np.ndarray,
                origin: np.ndarray, num_betas: int = NUM_BETAS):
    """PCA of the sampled population, expressed in Anny blendshape coefficients.

    coefficients: (n, K) Anny blendshape coefficients of n sampled people;
    tposed_skin_blendshapes: (K, V, 3) the T-posed skin offset of each blendshape (the T-posed
    skin is linear in the coefficients); origin: (n,) bool, the people whose mean becomes
    beta = 0 (the adults). Returns (c_origin (K,), E (K, num_betas), betas (n, num_betas),
    explained (num_betas,)): beta corresponds exactly to Anny's coefficients c_origin + E @ beta,
    each beta has unit variance over the sample, ``betas`` are the sample's own, and explained is
    each component's fraction of the total variance of the skin vertices.
    """
    c_mean = coefficients.mean(axis=0)
    cc = coefficients - c_mean
    G = tposed_skin_blendshapes.reshape(len(c_mean), -1)  # (K, 3V)
    # X = cc @ G is (n, 3V); its SVD comes from the small (n, K) matrix cc @ R.T, G.T = Q R.
    _, R = np.linalg.qr(G.T)
    S, sigma, _ = np.linalg.svd(cc @ R.T, full_matrices=False)
    explained = sigma**2 / np.sum(sigma**2)
    # Component k is X.T @ S[:, k] / sqrt(n) = G.T @ (cc.T @ S[:, k] / sqrt(n)): beta_k =
    # sqrt(n) S[:, k] has unit variance and zero mean over the sample.
    E = cc.T @ S[:, :num_betas] / np.sqrt(len(cc))
    betas = np.sqrt(len(cc)) * S[:, :num_betas]
    # Deterministic signs: the largest-magnitude vertex offset of each component is positive.
    dirs = G.T @ E
    peak = np.abs(dirs).argmax(axis=0)
    sign = np.sign(dirs[peak, np.arange(num_betas)])
    E, betas = E * sign, betas * sign
    # The origin moves to the adults' mean: a point of the same affine subspace, so nothing
    # about the space changes but which body beta = 0 is.
    shift = betas[origin].mean(axis=0)
    return c_mean + E @ shift, E, betas - shift, explained[:num_betas]


def shape_population(betas: np.ndarray, ages: np.ndarray,
                     bands: tuple[float, ...] = PRIOR_AGE_BANDS) -> ShapePopulation:
    """The sampled population as a Gaussian mixture over its betas: betas (n, NB) of people of
    ages (n,) years; one component per age band [bands[i], bands[i+1]) with the sample mean
    and covariance of its members, weighted by its share of the sample."""
    means, covs, weights, edges = [], [], [], []
    for lo, hi in zip(bands[:-1], bands[1:]):
        members = betas[(ages >= lo) & (ages < hi)]
        assert len(members) > 4 * betas.shape[1], f"too few people aged {lo}-{hi}"
        means.append(members.mean(axis=0))
        covs.append(np.cov(members, rowvar=False))
        weights.append(len(members) / len(betas))
        edges.append((lo, hi))
    weights = np.asarray(weights)
    return ShapePopulation(np.stack(means), np.stack(covs), weights / weights.sum(),
                           np.asarray(edges, dtype=np.float64))


def _fit_blend(targets: np.ndarray, candidates: np.ndarray, max_vertices: int):
    """Non-negative weights summing to 1 over at most max_vertices of the candidate points that
    reproduce the targets best in least squares.

    targets: (S,3) the landmark in S shapes; candidates: (S,C,3) candidate vertices in the same
    shapes. Returns (indices into C (n,), weights (n,), rms residual in metres)."""
    from scipy.optimize import nnls

    S, C, _ = candidates.shape
    A = candidates.transpose(0, 2, 1).reshape(S * 3, C)
    b = targets.reshape(S * 3)
    scale = 1e3  # a heavy row enforces sum(weights) = 1
    chosen = np.arange(C)
    for _ in range(2):
        Aa = np.vstack([A[:, chosen], scale * np.ones((1, len(chosen)))])
        x, _ = nnls(Aa, np.concatenate([b, [scale]]), maxiter=50 * len(chosen))
        order = np.argsort(-x, kind="stable")[:max_vertices]
        order = order[x[order] > 0]
        chosen = chosen[order]
    Aa = np.vstack([A[:, chosen], scale * np.ones((1, len(chosen)))])
    x, _ = nnls(Aa, np.concatenate([b, [scale]]))
    x = x / x.sum()
    rms = float(np.sqrt(np.mean((A[:, chosen] @ x - b) ** 2) * 3))
    return chosen, x, rms


def regressor_landmarks(shapes_rest: np.ndarray, skin_vertices: np.ndarray):
    """Nose, eyes and ears from Anny's COCO regressor, as small blends of skin vertices.

    shapes_rest: (S, V, 3) Anny A-pose rest vertices (all base-mesh vertices, SMPL axes) of S
    shapes. The COCO regressor is evaluated on all vertices (so the eye keypoints sit on
    the eyeballs as Anny defines them), then refitted over the LANDMARK_CANDIDATES skin vertices
    nearest to it at the mean shape. Returns {name: (skin indices (n,), weights (n,), rms m)};
    indices are positions in skin_vertices.
    """
    import torch
    from anny.paths import get_anny_root_dir

    coco = torch.load(get_anny_root_dir() / "data/keypoints/coco.pth", weights_only=True)
    out = {}
    mean_skin = shapes_rest.mean(axis=0)[skin_vertices]
    for name in ("nose", "left_eye", "right_eye", "left_ear", "right_ear"):
        w = coco[name].double().numpy()
        targets = np.einsum("v,svi->si", w / w.sum(), shapes_rest)
        d = np.linalg.norm(mean_skin - targets.mean(axis=0), axis=1)
        # stable: mirrored vertices of the midline's landmarks tie, and numpy's default sort
        # orders ties differently on different CPUs (its SIMD sorts)
        cand = np.argsort(d, kind="stable")[:LANDMARK_CANDIDATES]
        chosen, x, rms = _fit_blend(
            targets, shapes_rest[:, skin_vertices[cand]], LANDMARK_MAX_VERTICES
        )
        out[name] = (cand[chosen], x, rms)
    return out


def _foot_landmarks(rest_tpose_skin: np.ndarray, skin_vertices: np.ndarray,
                    skin_weights: np.ndarray):
    """Toes and heels picked on the foot surface of the mean T-posed rest (SMPL axes).

    rest_tpose_skin: (n, 3) skin vertices; skin_vertices: (n,) their Anny base-mesh indices;
    skin_weights: (n, 24) their SMPL skinning weights. Returns {name: (skin indices (1,),
    weights (1,), 0.0)}.

    The toe tips are the most anterior (largest z) skin vertex among those the MakeHuman default
    rig skins mostly to the distal phalanx of the big toe (`toe1-2`) or of the little toe
    (`toe5-3`): the tip of the toe, as OpenPose's foot keypoints mark it. The heel is the most
    posterior (smallest z) skin vertex among those skinned mostly to the SMPL ankle joint (the
    foot bone) in the lower half of the foot: the back of the heel above the sole. One vertex
    each (weight 1): shape blendshapes are smooth, so the extreme vertex of the mean shape
    stays at the tip for other shapes.
    """
    from anny.paths import get_anny_root_dir

    with open(get_anny_root_dir() / "data/mpfb2/rigs/standard/weights.default.json") as f:
        default_weights = json.load(f)["weights"]
    base_to_skin = {int(v): i for i, v in enumerate(skin_vertices)}
    out = {}
    for side, suffix in (("left", "L"), ("right", "R")):
        for name, bone in (("big_toe", f"toe1-2.{suffix}"), ("small_toe", f"toe5-3.{suffix}")):
            ids = [base_to_skin[v] for v, wt in default_weights[bone]
                   if wt >= 0.5 and v in base_to_skin]
            best = ids[int(np.argmax(rest_tpose_skin[ids, 2]))]
            out[f"{side}_{name}"] = (np.array([best]), np.array([1.0]), 0.0)
        ankle = SMPL_JOINT_NAMES.index(f"{side}_ankle")
        foot = np.nonzero(skin_weights.argmax(axis=1) == ankle)[0]
        ankle_y = rest_tpose_skin[foot, 1].max()
        low = foot[rest_tpose_skin[foot, 1] < 0.5 * (ankle_y + rest_tpose_skin[foot, 1].min())]
        best = low[int(np.argmin(rest_tpose_skin[low, 2]))]
        out[f"{side}_heel"] = (np.array([best]), np.array([1.0]), 0.0)
    return out


# Faces of the display mesh: a third of the skin's 24724 (8000 faces over 4018 vertices; SMPL's
# mesh has 13776). At 6000 and 4000 the shaded torso turns visibly faceted [looked at, 2026-12-17].
DISPLAY_FACES = 8000


def display_faces(vertices: np.ndarray, faces: np.ndarray, target: int) -> np.ndarray:
    """(target, 3) faces over a subset of `vertices` (V, 3): quadric edge collapses down to
    `target` faces, each collapsed vertex replaced by the vertex it was merged into, so that
    every remaining vertex stays an original one (the decimation library would move it)."""
    import fast_simplification   # build time only (requirements.txt's build block)

    _, _, collapses = fast_simplification.simplify(
        np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64),
        target_count=target, return_collapses=True)
    survivor = np.arange(len(vertices))
    survivor[collapses[:, 1]] = collapses[:, 0]     # [kept, removed], in collapse order
    while True:                                    # follow chains to the final survivor
        resolved = survivor[survivor]
        if np.array_equal(resolved, survivor):
            break
        survivor = resolved
    merged = survivor[faces]
    kept = (merged[:, 0] != merged[:, 1]) & (merged[:, 1] != merged[:, 2]) \
        & (merged[:, 0] != merged[:, 2])
    merged = merged[kept]
    _, first = np.unique(np.sort(merged, axis=1), axis=0, return_index=True)   # no duplicates
    return merged[np.sort(first)].astype(np.int64)


def build(model=None, log=print, details: dict | None = None) -> dict[str, np.ndarray]:
    """Build the open model arrays (the npz content) from an Anny model (load_anny_model() when
    None). Deterministic. When `details` is a dict it receives what ties the result to Anny:
    `c_mean` (K,) and `E` (K, NB) (beta -> Anny blendshape coefficients c_mean + E @ beta),
    `tpose_rotations` (24,3,3) SMPL-axes world rotations of the A-to-T re-posing,
    `skin_base_vertices` (surface_vertex_count,) Anny vertex index of each skin vertex,
    `explained` (NB,) PCA variance fractions, `population` (the ShapePopulation stored),
    `sample_betas` (n, NB) and `sample_ages` (n,) of the sampled people, and `landmark_rms`
    {name: fit rms in metres}."""
    t0 = time.time()
    if model is None:
        model = load_anny_model()
    log(f"anny model ready in {time.time() - t0:.1f} s")
    # --- the population sample (the PCA and the prior are made from it) and the rig.
    ages, c_sample, adults = population_sample(model)
    rig = open_rig(model, c_sample[adults].mean(axis=0))
    keep, n_skin, skin, faces = rig.keep, rig.n_skin, rig.skin, rig.faces
    W_anny, weights, A_smpl = rig.bone_weights, rig.weights, rig.tpose_rotations
    parents, A_bones = rig.parents, rig.bone_rotations

    # --- rest states in SMPL axes: template and blendshapes (vertices and bone heads).
    tv = _to_smpl_axes(model.template_vertices.numpy())
    bs = _to_smpl_axes(model.blendshapes.numpy())  # (K, V, 3)
    th = _to_smpl_axes(model.template_bone_heads.numpy())
    bh = _to_smpl_axes(model.bone_heads_blendshapes.numpy())  # (K, B, 3)

    # The re-posing is linear: apply it to the template and to each blendshape.
    T_template = repose_points(tv[keep], th, W_anny, A_bones, parents)
    T_blend = repose_points(bs[:, keep], bh, W_anny, A_bones, parents)  # (K, V', 3)
    log(f"re-posed template and {len(T_blend)} blendshapes in {time.time() - t0:.1f} s")

    c_mean, E, sample_betas, explained = shape_basis(c_sample, T_blend[:, :n_skin], adults)
    v_template = T_template + np.einsum("k,kvi->vi", c_mean, T_blend)
    shapedirs = np.einsum("kvi,kn->vin", T_blend, E)  # (V', 3, NB)
    log(f"PCA: {NUM_BETAS} components explain {100 * explained.sum():.3f} % "
        f"(first: {np.round(100 * explained[:4], 2).tolist()})")
    population = shape_population(sample_betas, ages)
    log(f"shape prior: {len(population.weights)} age bands, "
        f"{100 * population.weights[population.age_bands[:, 1] <= 18].sum():.1f} % under 18")

    # --- joint regressor: the mean of each joint's 8 helper cube vertices.
    J_regressor = np.zeros((24, len(keep)))
    for j in range(24):
        J_regressor[j, n_skin + 8 * j + np.arange(8)] = 1.0 / 8.0

    # --- landmarks.
    # (a spread over the whole population: the sample is sorted by age)
    fit_shapes = c_sample[np.linspace(0, len(c_sample) - 1, LANDMARK_FIT_SHAPES).astype(int)]
    rest_A = tv[None] + np.einsum("sk,kvi->svi", fit_shapes, bs)  # (S, V, 3) A-pose, all verts
    lms = regressor_landmarks(rest_A, skin)
    lms.update(_foot_landmarks(v_template[:n_skin], skin, weights[:n_skin]))
    lm_ids = np.zeros((len(LANDMARK_NAMES), LANDMARK_MAX_VERTICES), dtype=np.int64)
    lm_w = np.zeros((len(LANDMARK_NAMES), LANDMARK_MAX_VERTICES))
    for i, name in enumerate(LANDMARK_NAMES):
        ids, w, rms = lms[name]
        # by vertex: mirrored vertices of a midline landmark have equal weights up to
        # rounding, whose last bits (and so a by-weight order) differ between CPUs
        order = np.argsort(ids)
        ids, w = ids[order], w[order]
        lm_ids[i, : len(ids)] = ids
        lm_w[i, : len(ids)] = w
        log(f"landmark {name}: {len(ids)} vertices, fit rms {1000 * rms:.2f} mm")

    display = display_faces(v_template[:n_skin], faces, DISPLAY_FACES)
    log(f"display mesh: {len(display)} faces over {len(np.unique(display))} vertices")

    height = v_template[:n_skin, 1].max() - v_template[:n_skin, 1].min()
    log(f"{n_skin} skin + {len(keep) - n_skin} helper vertices, {len(faces)} faces, "
        f"height at beta=0 {height:.3f} m; built in {time.time() - t0:.1f} s")

    if details is not None:
        details.update(c_mean=c_mean, E=E, tpose_rotations=A_smpl, skin_base_vertices=skin,
                       explained=explained, population=population, sample_betas=sample_betas,
                       sample_ages=ages,
                       landmark_rms={name: lms[name][2] for name in LANDMARK_NAMES})
    kintree = np.stack([np.array(SMPL_PARENTS), np.arange(24)]).astype(np.int64)
    return {
        "v_template": v_template.astype(np.float32),
        "shapedirs": shapedirs.astype(np.float32),
        "J_regressor": J_regressor.astype(np.float32),
        "weights": weights.astype(np.float32),
        "kintree_table": kintree,
        "f": faces.astype(np.int32),
        "joint_names": np.array(SMPL_JOINT_NAMES),
        "landmark_names": np.array(LANDMARK_NAMES),
        "landmark_vertex_ids": lm_ids,
        "landmark_vertex_weights": lm_w.astype(np.float32),
        "surface_vertex_count": np.array(n_skin),
        "display_faces": display.astype(np.int32),
        "model_name": np.array(MODEL_NAME),
        "version": np.array(VERSION),
        "licence": np.array(LICENCE),
        **{name: value.astype(np.float64) for name, value in population.arrays().items()},
    }


def save(arrays: dict[str, np.ndarray], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        np.savez_compressed(f, **arrays)


def compare(built: dict[str, np.ndarray], path: Path, atol: float = 1e-6) -> list[str]:
    """Differences between freshly built arrays and a saved file (empty when they agree).
    Floats agree to atol (BLAS summation order may differ across machines), the rest exactly."""
    problems = []
    with np.load(path, allow_pickle=False) as saved:
        if set(saved.files) != set(built):
            problems.append(f"array names differ: {sorted(set(saved.files) ^ set(built))}")
        for name, value in built.items():
            if name not in saved.files:
                continue
            other = saved[name]
            if other.shape != value.shape or other.dtype != value.dtype:
                problems.append(f"{name}: {other.dtype}{other.shape} != {value.dtype}{value.shape}")
            elif value.dtype.kind == "f":
                err = float(np.max(np.abs(other - value))) if value.size else 0.0
                if err > atol:
                    problems.append(f"{name}: max difference {err:.3g} > {atol}")
            elif not np.array_equal(other, value):
                problems.append(f"{name}: differs")
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-o", "--output", type=Path, default=DEFAULT_OUTPUT,
                        help=f"output .npz (default {DEFAULT_OUTPUT})")
    parser.add_argument("--check", action="store_true",
                        help="rebuild into a temporary file and compare with the output file")
    args = parser.parse_args(argv)
    t0 = time.time()
    arrays = build(log=lambda msg: print(msg, file=sys.stderr))
    if args.check:
        with tempfile.TemporaryDirectory() as tmp:
            rebuilt = Path(tmp) / "rebuilt.npz"
            save(arrays, rebuilt)
            with np.load(rebuilt, allow_pickle=False) as fresh:
                problems = compare({k: fresh[k] for k in fresh.files}, args.output)
        for p in problems:
            print(f"{args.output}: {p}", file=sys.stderr)
        print("rebuild matches" if not problems else "rebuild DIFFERS", file=sys.stderr)
        return 1 if problems else 0
    save(arrays, args.output)
    size = os.path.getsize(args.output) / 1e6
    print(f"wrote {args.output} ({size:.2f} MB) in {time.time() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
