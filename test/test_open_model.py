"""The open body model (mfpm_ros/data/open_body_neutral.npz) against SMPL's conventions and
against Anny, the model it derives from. Real smplx, real anny, no mocks.

Anny is built once per module (about a minute the first time, then read from its cache: the
repository's `.cache/anny` unless ANNY_CACHE_DIR says otherwise).
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
MODEL_PATH = REPO / "mfpm_ros" / "data" / "open_body_neutral.npz"

CONTRACT_JOINTS = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hand", "right_hand",
)
CONTRACT_LANDMARKS = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_big_toe",
    "left_small_toe", "left_heel", "right_big_toe", "right_small_toe", "right_heel",
)
SMPL_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)


def smpl_layer(arrays: dict, batch_size: int, dtype=torch.float64):
    """smplx.SMPL over the npz arrays, through a data_struct (smplx always unpickles a path)."""
    import smplx

    class DataStruct:
        pass

    ds = DataStruct()
    for name, value in arrays.items():
        setattr(ds, name, value)
    ds.posedirs = np.zeros((arrays["v_template"].shape[0], 3, 207), np.float32)
    return smplx.SMPL(model_path="", data_struct=ds, create_transl=False,
                      batch_size=batch_size, dtype=dtype)


def landmark_points(arrays: dict, vertices: np.ndarray) -> dict[str, np.ndarray]:
    """name -> (3,) landmark position on (V,3) vertices."""
    ids, w = arrays["landmark_vertex_ids"], arrays["landmark_vertex_weights"]
    pts = np.einsum("ln,lni->li", w, vertices[ids])
    return dict(zip(arrays["landmark_names"].tolist(), pts))


@pytest.fixture(scope="module")
def arrays() -> dict:
    with np.load(MODEL_PATH, allow_pickle=False) as f:
        return {name: f[name] for name in f.files}


@pytest.fixture(scope="module")
def anny_model():
    import anny.paths

    if "ANNY_CACHE_DIR" not in os.environ:
        # A cache inside the repository (ignored by git) so CI and make share one build.
        anny.paths.set_anny_cache_path(REPO / ".cache" / "anny")
    from mfpm_ros.model import open_model_build

    return open_model_build.load_anny_model()


@pytest.fixture(scope="module")
def rebuilt(anny_model):
    """(arrays, details) of a fresh build (a few seconds once Anny is cached)."""
    from mfpm_ros.model import open_model_build

    details: dict = {}
    built = open_model_build.build(anny_model, log=lambda msg: None, details=details)
    return built, details


# ----------------------------------------------------------------------------------------------
# (a) format, and loading with numpy + smplx + torch only
# ----------------------------------------------------------------------------------------------


def test_file_format_matches_contract(arrays):
    V = arrays["v_template"].shape[0]
    n = int(arrays["surface_vertex_count"])
    assert arrays["v_template"].dtype == np.float32 and arrays["v_template"].shape == (V, 3)
    assert arrays["shapedirs"].shape == (V, 3, 10) and arrays["shapedirs"].dtype == np.float32
    assert "posedirs" not in arrays
    J = arrays["J_regressor"]
    assert J.shape == (24, V) and (J >= 0).all()
    np.testing.assert_allclose(J.sum(axis=1), 1.0, atol=1e-6)
    W = arrays["weights"]
    assert W.shape == (V, 24) and (W >= 0).all()
    np.testing.assert_allclose(W.sum(axis=1), 1.0, atol=1e-5)
    kt = arrays["kintree_table"]
    assert kt.dtype == np.int64 and kt.shape == (2, 24)
    assert kt[0, 1:].tolist() == list(SMPL_PARENTS[1:]) and kt[0, 0] in (-1, 4294967295)
    assert kt[1].tolist() == list(range(24))
    f = arrays["f"]
    assert f.dtype == np.int32 and f.shape[1] == 3
    # Faces cover exactly the skin; the helper vertices after it have none.
    assert np.array_equal(np.unique(f), np.arange(n))
    assert tuple(arrays["joint_names"].tolist()) == CONTRACT_JOINTS
    assert set(CONTRACT_LANDMARKS) <= set(arrays["landmark_names"].tolist())
    ids, lw = arrays["landmark_vertex_ids"], arrays["landmark_vertex_weights"]
    assert ids.dtype == np.int64 and lw.dtype == np.float32 and ids.shape == lw.shape
    assert ids.shape[0] == len(arrays["landmark_names"])
    assert (ids >= 0).all() and (ids < n).all() and (lw >= 0).all()
    np.testing.assert_allclose(lw.sum(axis=1), 1.0, atol=1e-6)
    # The shape population (a Gaussian per age band over the 10 betas): extra arrays that
    # loaders of SMPL files never need.
    C = arrays["shape_prior_weights"].shape[0]
    assert arrays["shape_prior_means"].shape == (C, 10)
    assert arrays["shape_prior_covariances"].shape == (C, 10, 10)
    assert arrays["shape_prior_age_bands"].shape == (C, 2)
    np.testing.assert_allclose(arrays["shape_prior_weights"].sum(), 1.0, atol=1e-9)
    assert str(arrays["model_name"]) == "open_body_neutral"
    assert str(arrays["version"]) and "Anny" in str(arrays["licence"])
    # "a few MB"
    assert MODEL_PATH.stat().st_size < 5e6


def test_loads_with_numpy_smplx_torch_only():
    """In a fresh interpreter that imports nothing but numpy, torch and smplx: the T-pose at
    beta = 0 is 1.60-1.80 m tall with horizontal arms reaching far from the body."""
    script = textwrap.dedent(f"""
        import sys, numpy as np, torch, smplx
        with np.load({str(MODEL_PATH)!r}, allow_pickle=False) as f:
            arrays = {{k: f[k] for k in f.files}}
        class DataStruct: pass
        ds = DataStruct()
        for k, v in arrays.items(): setattr(ds, k, v)
        ds.posedirs = np.zeros((arrays["v_template"].shape[0], 3, 207), np.float32)
        smpl = smplx.SMPL(model_path="", data_struct=ds, create_transl=False)
        out = smpl()
        v = out.vertices[0].detach().numpy()
        J = out.joints[0, :24].detach().numpy()
        n = int(arrays["surface_vertex_count"])
        assert not any(m.split(".")[0] in ("anny", "mfpm_ros", "warp") for m in sys.modules)
        names = arrays["joint_names"].tolist()
        j = {{name: J[i] for i, name in enumerate(names)}}
        print(v[:n, 1].max() - v[:n, 1].min())
        for side in ("left", "right"):
            print(*j[side + "_shoulder"], *j[side + "_elbow"], *j[side + "_wrist"])
    """)
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                            timeout=300, cwd="/")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()[-3:]
    height = float(lines[0])
    assert 1.60 <= height <= 1.80, height
    for line, sign in zip(lines[1:], (1.0, -1.0)):
        shoulder, elbow, wrist = np.array(line.split(), dtype=float).reshape(3, 3)
        # Arms horizontal and straight along +x (left) / -x (right), SMPL's T-pose.
        assert abs(wrist[1] - shoulder[1]) < 0.01 and abs(elbow[1] - shoulder[1]) < 0.01
        assert abs(wrist[2] - shoulder[2]) < 0.01
        assert sign * (wrist[0] - shoulder[0]) > 0.4


def test_rest_pose_axes(arrays):
    """y up, facing +z, the body's left at +x, feet on the floor below the pelvis."""
    v = arrays["v_template"][: int(arrays["surface_vertex_count"])]
    J = arrays["J_regressor"] @ arrays["v_template"]
    j = {name: J[i] for i, name in enumerate(CONTRACT_JOINTS)}
    assert j["head"][1] > j["neck"][1] > j["spine3"][1] > j["pelvis"][1] > j["left_knee"][1]
    assert j["left_hip"][0] > 0 > j["right_hip"][0]
    assert j["left_shoulder"][0] > 0 > j["right_shoulder"][0]
    assert j["left_foot"][2] > j["left_ankle"][2]  # toes point forward
    assert v[:, 1].min() < j["left_ankle"][1] - 0.05
    # Left-right mirror symmetry of the template (MakeHuman's mesh is symmetric).
    mirrored = J * np.array([-1.0, 1.0, 1.0])
    pairs = [CONTRACT_JOINTS.index(n.replace("left", "right")) if "left" in n else
             CONTRACT_JOINTS.index(n.replace("right", "left")) if "right" in n else i
             for i, n in enumerate(CONTRACT_JOINTS)]
    np.testing.assert_allclose(mirrored[pairs], J, atol=1e-4)


def test_shape_space_covers_children_and_adults(arrays):
    """beta = 0 is the mean adult; the population's age bands run from small children to the
    elderly: the mean body of each band is as tall as people of that age, and the
    adult bands' +-2 sd stay plausible adult heights."""
    pop = {k: arrays[f"shape_prior_{k}"] for k in ("means", "covariances", "weights", "age_bands")}
    n = int(arrays["surface_vertex_count"])

    def heights(betas):
        smpl = smpl_layer(arrays, batch_size=len(betas))
        v = smpl(betas=torch.as_tensor(betas)).vertices.detach().numpy()[:, :n]
        return v[:, :, 1].max(axis=1) - v[:, :, 1].min(axis=1)

    assert 1.60 <= heights(np.zeros((1, 10)))[0] <= 1.80
    bands = pop["age_bands"]
    assert bands[0, 0] <= 4.0 and bands[-1, 1] >= 90.0
    mean_heights = heights(pop["means"])
    # Anny's own (WHO-calibrated) age -> height; a band of children 4-6 years old about 1.1 m
    youngest = mean_heights[0]
    assert 0.95 < youngest < 1.25, youngest
    children = bands[:, 1] <= 14.0
    assert (np.diff(mean_heights[children]) > 0.05).all()  # children grow
    adult = (bands[:, 0] >= 18.0)
    assert (np.abs(mean_heights[adult] - 1.69) < 0.05).all(), mean_heights
    # children are about 15 % of the population (EU age structure)
    assert 0.10 < pop["weights"][bands[:, 1] <= 18.0].sum() < 0.20
    for k in np.nonzero(adult)[0]:
        sd = np.sqrt(np.diag(pop["covariances"][k]))
        ends = pop["means"][k] + np.diag(2 * sd)
        both = np.concatenate([ends, pop["means"][k] - np.diag(2 * sd)])
        h = heights(both)
        assert 1.40 < h.min() and h.max() < 2.05, h


# ----------------------------------------------------------------------------------------------
# (b) posing: the open model against Anny under the equivalent Anny pose
# ----------------------------------------------------------------------------------------------


def anny_equivalent_pose(model, rest_heads_smpl, smpl_rotations, transl, tpose_rotations):
    """Anny `local-ref` delta transforms (B, nbones, 4, 4), in Anny's axes, that pose Anny like
    the open model posed with smpl_rotations.

    rest_heads_smpl: (B, nbones, 3) Anny A-pose bone heads in SMPL axes; smpl_rotations:
    (B, 24, 3, 3) SMPL local joint rotations; transl: (B, 3); tpose_rotations: (24, 3, 3) world
    rotations of the A-to-T re-posing. Each Anny bone takes the world rotation G_j A_j of its
    SMPL joint j (G_j: SMPL's world rotation for the pose, A_j: the A-to-T rotation), i.e. the
    A-to-T re-posing composed with the pose. The finger base bones merged into SMPL's hand joint
    also get the translation that keeps them rigid with it (SMPL's hand turns about the middle
    knuckle, Anny's fingers about their own knuckles).
    """
    from mfpm_ros.model import open_model_build as ob

    C = torch.as_tensor(ob.ANNY_TO_SMPL, dtype=torch.float64)
    labels, parents = list(model.bone_labels), list(model.bone_parents)
    B = smpl_rotations.shape[0]
    G = [smpl_rotations[:, 0]]
    for j in range(1, 24):
        G.append(G[SMPL_PARENTS[j]] @ smpl_rotations[:, j])
    world = torch.stack(G, 1) @ torch.as_tensor(tpose_rotations, dtype=torch.float64)
    A = torch.stack([world[:, ob.anny_bone_to_smpl(label)] for label in labels], 1)
    A[:, labels.index("Root")] = torch.eye(3, dtype=torch.float64)
    h = rest_heads_smpl

    def chain(b, p, w):  # posed head of b when it follows its parent rigidly
        return w[:, p] + (A[:, p] @ (h[:, b] - h[:, p])[..., None])[..., 0]

    w = torch.zeros_like(h)
    D = torch.zeros(B, len(labels), 4, 4, dtype=torch.float64)
    D[..., 3, 3] = 1.0
    for b, p in enumerate(parents):
        if p < 0:
            w[:, b] = h[:, b] + transl  # so the root's delta maps the rest onto itself + transl
            D[:, b, :3, :3] = torch.eye(3, dtype=torch.float64)
            D[:, b, :3, 3] = w[:, b] @ C  # C^T w as row vectors
            continue
        j = ob.anny_bone_to_smpl(labels[b])
        jb = labels.index(ob.SMPL_BONES[j])
        if b == jb or j == ob.anny_bone_to_smpl(labels[p]):
            w[:, b] = chain(b, p, w)
        else:
            w_joint = chain(jb, parents[jb], w)
            w[:, b] = w_joint + (A[:, b] @ (h[:, b] - h[:, jb])[..., None])[..., 0]
        offset = (A[:, p].transpose(-1, -2) @ (w[:, b] - chain(b, p, w))[..., None])[..., 0]
        D[:, b, :3, :3] = C.T @ (A[:, p].transpose(-1, -2) @ A[:, b]) @ C
        D[:, b, :3, 3] = offset @ C
    return D


def pose_anny(model, coefficients, deltas):
    """Anny's own forward (its skinning) for blendshape coefficients (B, K) and local-ref
    deltas: (bone heads (B, nbones, 3), vertices (B, V, 3)), both in SMPL axes."""
    from anny.models.rigged_model import RiggedModelWithLinearBlendShapes
    from mfpm_ros.model import open_model_build as ob

    C = torch.as_tensor(ob.ANNY_TO_SMPL, dtype=torch.float64)
    # The Anny subclass's forward takes phenotypes; the base forward takes the coefficients.
    out = RiggedModelWithLinearBlendShapes.forward(
        model, deltas, coefficients, pose_parameterization="local-ref")
    return out["bone_poses"][..., :3, 3] @ C.T, out["vertices"] @ C.T


@pytest.fixture(scope="module")
def posed_pair(arrays, anny_model, rebuilt):
    """20 random shapes (beta ~ N(0, 1), unit variance over the population) in 20 random
    poses, on both models."""
    from smplx.lbs import batch_rodrigues
    from mfpm_ros.model import open_model_build as ob

    _, details = rebuilt
    B = 20
    g = torch.Generator().manual_seed(7)
    betas = torch.randn(B, 10, generator=g, dtype=torch.float64)
    global_orient = torch.randn(B, 3, generator=g, dtype=torch.float64)
    # 0.4 rad per axis-angle component: typical joint rotations of 40 degrees, a hard test.
    body_pose = 0.4 * torch.randn(B, 69, generator=g, dtype=torch.float64)
    transl = 0.5 * torch.randn(B, 3, generator=g, dtype=torch.float64)
    out = smpl_layer(arrays, B)(betas=betas, global_orient=global_orient,
                                body_pose=body_pose, transl=transl)
    # beta is exactly Anny's blendshape coefficients c_mean + E beta (see adult_shape_basis).
    coeffs = (torch.as_tensor(details["c_mean"])[None]
              + betas @ torch.as_tensor(details["E"]).T)
    m = anny_model
    C = torch.as_tensor(ob.ANNY_TO_SMPL)
    heads = (m.template_bone_heads[None]
             + torch.einsum("bk,kji->bji", coeffs, m.bone_heads_blendshapes)) @ C.T
    R = batch_rodrigues(torch.cat([global_orient, body_pose], 1).reshape(-1, 3))
    deltas = anny_equivalent_pose(m, heads, R.reshape(B, 24, 3, 3), transl,
                                  details["tpose_rotations"])
    anny_heads, anny_vertices = pose_anny(m, coeffs, deltas)
    return dict(smpl_joints=out.joints[:, :24].detach(), smpl_vertices=out.vertices.detach(),
                anny_heads=anny_heads, anny_vertices=anny_vertices, details=details)


def test_joints_equal_anny_bone_heads(posed_pair, anny_model):
    from mfpm_ros.model import open_model_build as ob

    labels = list(anny_model.bone_labels)
    idx = [labels.index(bone) for bone in ob.SMPL_BONES]
    err = (posed_pair["anny_heads"][:, idx] - posed_pair["smpl_joints"]).norm(dim=-1)
    # Measured: 7e-8 m (float32 storage); the requirement is 1 mm.
    assert err.max() < 1e-3, err.max()


def test_vertices_match_anny_skinning(posed_pair, arrays):
    n = int(arrays["surface_vertex_count"])
    skin = posed_pair["details"]["skin_base_vertices"]
    err = (posed_pair["anny_vertices"][:, skin] - posed_pair["smpl_vertices"][:, :n]).norm(dim=-1)
    # Baking the T-pose into the template changes linear blend skinning where a vertex blends
    # joints that the A-to-T re-posing turns differently (shoulders, armpits, elbows, wrists):
    # blend(G) * blend(T) != blend(G * T). Measured on these 20 poses (40 degree rotations):
    # mean 0.26 mm, 99th percentile 6.2 mm, max 23.5 mm (upper back / shoulder); another seed
    # gave 0.26 / 6.4 / 27.6 mm.
    assert err.mean() < 1e-3, err.mean()
    assert np.percentile(err.numpy(), 99) < 0.010
    assert err.max() < 0.040, err.max()
    # Where no such blend happens (83 % of the skin) the two agree to float32 round-off
    # (measured 1e-7 m).
    tpose = posed_pair["details"]["tpose_rotations"]
    W = arrays["weights"][:n]
    reposed = np.array([not np.allclose(tpose[j], np.eye(3)) for j in range(24)])
    mixed = ((W[:, reposed] > 0).any(axis=1) & (W[:, ~reposed] > 0).any(axis=1))
    mixed |= (W[:, reposed] > 0).sum(axis=1) > 1
    assert (~mixed).sum() > 0.8 * n
    assert err[:, ~mixed].max() < 2e-5, err[:, ~mixed].max()


def anny_tposed_people(anny_model, arrays, details, phenotypes):
    """Anny's own forward: people of the given (n, P) phenotypes T-posed by Anny's skinning
    (the open model's A-to-T rotations as Anny pose deltas). Returns (skin vertices (n, V, 3)
    minus the open model's template, Anny's SMPL-joint bone heads (n, 24, 3))."""
    from mfpm_ros.model import open_model_build as ob

    m = anny_model
    n = int(arrays["surface_vertex_count"])
    B = phenotypes.shape[0]
    coeffs = ob.phenotype_coefficients(m, phenotypes)
    C = torch.as_tensor(ob.ANNY_TO_SMPL)
    heads = (m.template_bone_heads[None]
             + torch.einsum("bk,kji->bji", coeffs, m.bone_heads_blendshapes)) @ C.T
    eye = torch.eye(3, dtype=torch.float64).expand(B, 24, 3, 3)
    deltas = anny_equivalent_pose(m, heads, eye, torch.zeros(B, 3, dtype=torch.float64),
                                  details["tpose_rotations"])
    posed_heads, verts = pose_anny(m, coeffs, deltas)
    labels = list(m.bone_labels)
    joints = posed_heads[:, [labels.index(b) for b in ob.SMPL_BONES]].numpy()
    return verts[:, details["skin_base_vertices"]].numpy() - arrays["v_template"][:n], joints


def fit_betas(arrays, offsets, anny_joints):
    """Least-squares betas of skin offsets (n, V, 3) from the template. Returns (betas (n, 10),
    per-vertex residuals (n, V) m, joint errors of those betas against Anny's (n, 24) m)."""
    n = int(arrays["surface_vertex_count"])
    S = arrays["shapedirs"][:n].reshape(-1, 10).astype(np.float64)
    B = len(offsets)
    betas, *_ = np.linalg.lstsq(S, offsets.reshape(B, -1).T, rcond=None)
    resid = np.linalg.norm((S @ betas).T.reshape(B, n, 3) - offsets, axis=-1)
    v = arrays["v_template"].astype(np.float64)[None] + np.einsum(
        "vin,bn->bvi", arrays["shapedirs"].astype(np.float64), betas.T)
    joints = np.einsum("jv,bvi->bji", arrays["J_regressor"].astype(np.float64), v)
    return betas.T, resid, np.linalg.norm(joints - anny_joints, axis=-1)


@pytest.fixture(scope="module")
def anny_people(arrays, anny_model, rebuilt):
    """People Anny makes with its own phenotype sampler (seeds the build never used), T-posed
    by Anny itself: 20 adults (18-65), 20 children (4-17) and 20 elderly (65-90), with their
    least-squares betas."""
    from mfpm_ros.model import open_model_build as ob

    _, details = rebuilt
    rng = np.random.default_rng(2024)
    groups = {"adults": ob.sample_adult_phenotypes(anny_model, 20, seed=12345)}
    for name, ages in (("children", (4.0, 18.0)), ("elderly", (65.0, 90.0))):
        age = rng.uniform(*ages, 20)
        groups[name] = ob.sample_phenotypes(anny_model, age, seed=len(name) + 999)
        groups[name + "_ages"] = age
    out = {}
    for name in ("adults", "children", "elderly"):
        offsets, joints = anny_tposed_people(anny_model, arrays, details, groups[name])
        out[name] = fit_betas(arrays, offsets, joints)
    out["children_ages"] = groups["children_ages"]
    return out


def test_adults_children_elderly_are_reproduced_by_ten_betas(anny_people):
    """Random Anny people, T-posed by Anny itself, fitted by the 10 betas (least squares on
    the skin): adults as accurately as the adult-only shape space did (0.86 mm mean; the
    limit is 1.5 mm), children far better (8.7 mm in the adult-only space)."""
    betas, resid, joint_err = anny_people["adults"]
    # Measured: mean 1.13 mm, max 17 mm; joints of the fitted betas 1.2 mm mean, 9 mm max
    # (the adult-only space on the same people: 0.71 mm, joints 0.74 mm).
    assert resid.mean() < 0.0015, resid.mean()
    assert resid.max() < 0.030, resid.max()
    assert joint_err.mean() < 0.002, joint_err.mean()
    assert np.abs(betas).max() < 5.0   # from the same distribution: a few sd at most
    betas, resid, joint_err = anny_people["children"]
    # Measured: mean 1.8 mm, max 17 mm; joints 2.3 mm mean, 17 mm max (the adult-only space:
    # 9.8 mm, joints 14.6 mm).
    assert resid.mean() < 0.003, resid.mean()
    assert resid.max() < 0.035, resid.max()
    assert joint_err.mean() < 0.0035, joint_err.mean()
    betas, resid, joint_err = anny_people["elderly"]
    # Measured: 1.1 mm (the adult-only space: 1.8 mm).
    assert resid.mean() < 0.002, resid.mean()


def _log_gaussians(x, means, covs):
    """(n, C) log N(x_i; means_c, covs_c) for x (n, D)."""
    L = np.linalg.cholesky(covs)                                            # (C, D, D)
    diff = x[:, None, :] - means[None]                                      # (n, C, D)
    z = np.linalg.solve(L[None], diff[..., None])[..., 0]
    logdet = 2 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(-1)
    return -0.5 * ((z * z).sum(-1) + logdet + x.shape[1] * np.log(2 * np.pi))


def test_shape_prior_knows_the_population(arrays, anny_people):
    """The stored prior on people it never saw: they are far more probable under the age-band
    mixture than under the unit Gaussian around the adult mean it replaces, a child's betas
    are most probable under a band near the child's age, and the fitter's E_beta is the
    mixture's negative log-density (its best component) on SMPLify's scale."""
    from mfpm_ros.fitting import priors
    from mfpm_ros.model.population import population_from_arrays

    pop = population_from_arrays(arrays, 10)
    betas = np.concatenate([anny_people[g][0] for g in ("adults", "children", "elderly")])
    log_comp = _log_gaussians(betas, pop.means, pop.covariances) + np.log(pop.weights)
    log_mix = np.logaddexp.reduce(log_comp, axis=1)
    log_unit = _log_gaussians(betas, np.zeros((1, 10)), np.eye(10)[None])[:, 0]
    # Measured: mean log-likelihood per person -10.2 against -15.3.
    assert log_mix.mean() > log_unit.mean() + 3.0, (log_mix.mean(), log_unit.mean())
    kids = slice(20, 40)
    ages = anny_people["children_ages"]
    centre = pop.age_bands[log_comp[kids].argmax(axis=1)].mean(axis=1)
    # Measured: the best band's centre 0.8 years from the true age on average.
    assert np.abs(centre - ages).mean() < 2.5, np.c_[ages, centre]

    class Model:           # what population_prior reads of a BodyModel
        name = "open_body_neutral"
        shape_population = pop

    prior = priors.population_prior(Model)
    energy = (priors.shape_residuals(torch.as_tensor(betas), 1.0, prior) ** 2).sum(-1).numpy()
    best = log_comp.max(axis=1)
    # energy = -2 log(w_k N_k) of the best component k, up to one constant for all people
    offset = energy + 2 * best
    np.testing.assert_allclose(offset, offset[0], atol=1e-6)
    # Children under 10: as probable under the population prior as adults are, while
    # |beta|^2 makes them outliers. Measured: mean energy young 12.5 vs adults 20.4;
    # |beta|^2 young 23.6 vs adults 7.8.
    young = np.arange(20, 40)[ages < 10]
    unit = (betas ** 2).sum(-1)
    assert energy[young].mean() < energy[:20].mean() + 3.0, (energy[young], energy[:20])
    assert unit[young].mean() > 2.0 * unit[:20].mean(), (unit[young], unit[:20])


# ----------------------------------------------------------------------------------------------
# (c) the committed file is what the builder makes
# ----------------------------------------------------------------------------------------------


def test_rebuild_reproduces_committed_file(rebuilt):
    from mfpm_ros.model import open_model_build

    built, details = rebuilt
    assert open_model_build.compare(built, MODEL_PATH) == []
    # Measured: 10 components explain 99.976 % of the population's skin variance.
    assert details["explained"].sum() > 0.999


# ----------------------------------------------------------------------------------------------
# (d) landmarks where they belong on the rest model
# ----------------------------------------------------------------------------------------------


def test_landmarks_on_rest_model(arrays):
    v = arrays["v_template"]
    J = arrays["J_regressor"] @ v
    j = {name: J[i] for i, name in enumerate(CONTRACT_JOINTS)}
    lm = landmark_points(arrays, v)
    assert lm["nose"][2] > j["head"][2] + 0.05  # in front of the head
    assert abs(lm["nose"][0]) < 0.005
    assert lm["left_eye"][0] > 0.015 and lm["right_eye"][0] < -0.015
    for side in ("left", "right"):
        assert lm[f"{side}_eye"][1] > lm["nose"][1]  # eyes above the nose tip
        assert lm[f"{side}_eye"][2] > j["head"][2] + 0.04  # on the face
        assert lm[f"{side}_heel"][2] < j[f"{side}_ankle"][2] - 0.03  # behind the ankle
        assert lm[f"{side}_big_toe"][2] > j[f"{side}_foot"][2]  # beyond the ball of the foot
        assert lm[f"{side}_small_toe"][2] > j[f"{side}_ankle"][2] + 0.08
        for name in ("heel", "big_toe", "small_toe"):
            assert lm[f"{side}_{name}"][1] < j[f"{side}_ankle"][1]  # below the ankle
    assert lm["left_ear"][0] > j["head"][0] + 0.05 and lm["right_ear"][0] < j["head"][0] - 0.05
    # The big toe is medial to the small toe.
    assert abs(lm["left_big_toe"][0]) < abs(lm["left_small_toe"][0])
    assert abs(lm["right_big_toe"][0]) < abs(lm["right_small_toe"][0])


def test_face_landmarks_follow_anny_coco_keypoints_when_posed(posed_pair, arrays):
    """Anny's own COCO keypoint regressor (its data file, over all its vertices, eyeballs
    included) applied to Anny's own posed mesh (its skinning) against the open model's nose, eye
    and ear landmarks on the open model's posed mesh (smplx), for 20 random adult shapes in 20
    random poses: the landmarks are where Anny puts those keypoints, not just where the builder
    says its fit put them."""
    from anny.paths import get_anny_root_dir

    coco = torch.load(get_anny_root_dir() / "data/keypoints/coco.pth", weights_only=True)
    anny_vertices = posed_pair["anny_vertices"].numpy()
    ours = [landmark_points(arrays, v) for v in posed_pair["smpl_vertices"].numpy()]
    errors = {}
    for name in ("nose", "left_eye", "right_eye", "left_ear", "right_ear"):
        w = coco[name].double().numpy()
        theirs = np.einsum("v,bvi->bi", w / w.sum(), anny_vertices)
        errors[name] = np.linalg.norm(theirs - np.stack([o[name] for o in ours]), axis=-1)
    # Measured (mean / max over the 20): nose 1.11 / 1.21 mm, eyes 0.33 / 0.66 mm, ears 0.64 /
    # 0.74 mm; bounds about twice the worst.
    assert max(e.mean() for e in errors.values()) < 0.0023, {k: e.mean() for k, e in errors.items()}
    assert max(e.max() for e in errors.values()) < 0.0025, {k: e.max() for k, e in errors.items()}
