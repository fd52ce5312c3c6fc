"""Loading body models: the packaged open model, SMPL-layout `.pkl` / `.npz` files, the body part
of SMPL-H / SMPL-X files, and one clear ModelFileError for each kind of broken file.

Real SMPL files are licence-gated and not available here, so small generated files in their
exact layouts stand in: a chumpy-pickled array (through a throw-away module named `chumpy`, so
the pickle references `chumpy.ch.Ch` exactly as the official files do), a scipy sparse
`J_regressor`, latin-1 / protocol 2, and a hand-written Python 2 byte stream.

`synthetic_smpl_arrays` is also used by test_forward.py.
"""
from __future__ import annotations

import pickle
import struct
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
import smplx
import torch

from mfpm_ros.model.body_model import (
    LANDMARK_NAMES, OPEN_MODEL, SMPL_JOINT_NAMES, SMPL_LANDMARK_VERTICES, SMPL_PARENTS,
    SMPLX_LANDMARK_VERTICES, BodyModel, ModelFileError, load_body_model, open_model_path)
from mfpm_ros.model.safe_pickle import UnsafePickleError, safe_load_pickle

# ---------------------------------------------------------------------------------------------
# Synthetic SMPL-family arrays
# ---------------------------------------------------------------------------------------------

# A T-pose skeleton (metres, y up, facing +z, body's left = +x), roughly SMPL's proportions.
_REST_JOINTS = np.array([
    [0.00, 0.90, 0.00], [0.09, 0.82, 0.00], [-0.09, 0.82, 0.00], [0.00, 1.00, -0.01],
    [0.10, 0.47, 0.01], [-0.10, 0.47, 0.01], [0.00, 1.12, 0.00], [0.10, 0.08, -0.03],
    [-0.10, 0.08, -0.03], [0.00, 1.18, 0.01], [0.11, 0.02, 0.09], [-0.11, 0.02, 0.09],
    [0.00, 1.42, -0.01], [0.07, 1.37, 0.00], [-0.07, 1.37, 0.00], [0.00, 1.52, 0.03],
    [0.17, 1.39, -0.01], [-0.17, 1.39, -0.01], [0.43, 1.39, -0.02], [-0.43, 1.39, -0.02],
    [0.68, 1.39, -0.01], [-0.68, 1.39, -0.01], [0.77, 1.38, -0.01], [-0.77, 1.38, -0.01],
])


def _family_parents(family: str) -> list[int]:
    parents = list(SMPL_PARENTS[:22])
    if family == "SMPL":
        return list(SMPL_PARENTS)
    if family == "SMPL-X":
        parents += [15, 15, 15]  # jaw, left eye, right eye
    for wrist in (20, 21):       # 5 fingers x 3 joints: index, middle, pinky, ring, thumb
        for _finger in range(5):
            first = len(parents)
            parents += [wrist, first, first + 1]
    return parents


def _family_joints(family: str, parents: list[int], rng) -> np.ndarray:
    joints = list(_REST_JOINTS[:22]) if family != "SMPL" else list(_REST_JOINTS)
    if family == "SMPL-X":
        joints += [[0.0, 1.50, 0.06], [0.03, 1.58, 0.08], [-0.03, 1.58, 0.08]]
    for joint in range(len(joints), len(parents)):
        side = 1.0 if _is_left(joint, parents) else -1.0
        joints.append(np.asarray(joints[parents[joint]]) + [side * 0.03, -0.005, 0.0]
                      + rng.normal(0, 0.004, 3))
    return np.asarray(joints, dtype=np.float64)


def _is_left(joint: int, parents: list[int]) -> bool:
    while joint >= 22:
        joint = parents[joint]
    return joint == 20


def synthetic_smpl_arrays(num_vertices: int = 600, family: str = "SMPL", seed: int = 0,
                          num_shape: int = 10, with_posedirs: bool = True,
                          with_landmarks: bool = False) -> dict[str, np.ndarray]:
    """Random but valid arrays in an SMPL-family file's layout: vertices scattered along the
    bones of a T-posed skeleton, each skinned to its bone's joint and that joint's parent, a
    J_regressor averaging each joint's own vertices, random shape and pose directions."""
    rng = np.random.default_rng(seed)
    parents = _family_parents(family)
    num_joints = len(parents)
    joints = _family_joints(family, parents, rng)
    children = {j: [c for c in range(num_joints) if parents[c] == j] for j in range(num_joints)}
    owner = np.concatenate([np.arange(num_joints),
                            rng.integers(0, num_joints, num_vertices - num_joints)])
    vertices = np.empty((num_vertices, 3))
    for v, j in enumerate(owner):
        end = joints[children[j]].mean(0) if children[j] else joints[j] + [0, 0.03, 0.02]
        vertices[v] = joints[j] + rng.uniform(0, 1) * (end - joints[j]) + rng.normal(0, 0.03, 3)
    weights = np.zeros((num_vertices, num_joints))
    own = rng.uniform(0.5, 1.0, num_vertices)
    weights[np.arange(num_vertices), owner] = own
    parent_of_owner = np.array([parents[j] if j > 0 else 0 for j in owner])
    weights[np.arange(num_vertices), parent_of_owner] += 1.0 - own
    j_regressor = np.zeros((num_joints, num_vertices))
    for j in range(num_joints):
        mine = np.flatnonzero(owner == j)
        j_regressor[j, mine] = rng.uniform(0.2, 1.0, mine.size)
    j_regressor /= j_regressor.sum(1, keepdims=True)
    arrays = {
        "v_template": vertices,
        "shapedirs": rng.normal(0, 0.01, (num_vertices, 3, num_shape)),
        "J_regressor": j_regressor,
        "weights": weights,
        "kintree_table": np.stack([np.array([2**32 - 1] + parents[1:], dtype=np.int64),
                                   np.arange(num_joints)]).astype(np.uint32),
        "f": rng.integers(0, num_vertices, (num_vertices, 3)).astype(np.uint32),
    }
    if with_posedirs:
        arrays["posedirs"] = rng.normal(0, 0.003, (num_vertices, 3, 9 * (num_joints - 1)))
    if with_landmarks:
        arrays.update(_synthetic_landmarks(vertices, owner, rng))
    return arrays


def _synthetic_landmarks(vertices, owner, rng) -> dict[str, np.ndarray]:
    """Blends of 1-3 vertices of the head (face points) and feet (toes, heels)."""
    part = {"nose": 15, "left_eye": 15, "right_eye": 15, "left_ear": 15, "right_ear": 15,
            "left_big_toe": 10, "left_small_toe": 10, "left_heel": 7,
            "right_big_toe": 11, "right_small_toe": 11, "right_heel": 8}
    ids = np.zeros((len(LANDMARK_NAMES), 3), dtype=np.int64)
    weights = np.zeros((len(LANDMARK_NAMES), 3), dtype=np.float32)
    for row, name in enumerate(LANDMARK_NAMES):
        candidates = np.flatnonzero(owner == part[name])
        count = int(rng.integers(1, 4))
        ids[row, :count] = rng.choice(candidates, count, replace=candidates.size < count)
        w = rng.uniform(0.2, 1.0, count)
        weights[row, :count] = w / w.sum()
        weights[row] /= weights[row].sum()
    return {"landmark_names": np.array(LANDMARK_NAMES), "landmark_vertex_ids": ids,
            "landmark_vertex_weights": weights}


def as_float32(arrays: dict) -> dict:
    """float64 -> float32 (as real files and the open model store them)."""
    return {k: v.astype(np.float32) if isinstance(v, np.ndarray) and v.dtype == np.float64 else v
            for k, v in arrays.items()}


def write_npz(path: Path, arrays: dict) -> Path:
    np.savez(path, **arrays)
    return path


# --- pickles in the official files' layout ---------------------------------------------------

_FAKE_CHUMPY = textwrap.dedent('''
    """Throw-away stand-in so pickles name `chumpy.ch.Ch`, as real SMPL files do."""
''')
_FAKE_CHUMPY_CH = textwrap.dedent('''
    import numpy as np

    class Ch(object):
        """Pickles like a plain chumpy array: its __dict__ minus the weak caches."""
        def __init__(self, x):
            self.x = np.asarray(x, dtype=np.float64)
            self._dirty_vars = set(["x"])
            self._itr = None
            self._make_dense = False
            self._make_sparse = False
            self._depends_on_deps = {}

        def __getstate__(self):
            return dict(self.__dict__)
''')


def write_chumpy_pickle(path: Path, arrays: dict, tmp_dir: Path, protocol: int = 2) -> Path:
    """Pickle like the official `.pkl` files: v_template, shapedirs, posedirs and weights as
    `chumpy.ch.Ch`, J_regressor as scipy csc_matrix, the rest as ndarrays. A fake `chumpy`
    package in a temp dir is importable only while pickling."""
    package = tmp_dir / "fake_chumpy_site" / "chumpy"
    package.mkdir(parents=True, exist_ok=True)
    (package / "__init__.py").write_text(_FAKE_CHUMPY)
    (package / "ch.py").write_text(_FAKE_CHUMPY_CH)
    sys.path.insert(0, str(package.parent))
    try:
        import chumpy.ch
        data = {}
        for key, value in arrays.items():
            if key in ("v_template", "shapedirs", "posedirs", "weights"):
                data[key] = chumpy.ch.Ch(value)
            elif key == "J_regressor":
                data[key] = sp.csc_matrix(value)
            else:
                data[key] = value
        data["bs_type"] = "lrotmin"
        data["bs_style"] = "lbs"
        path.write_bytes(pickle.dumps(data, protocol=protocol))
    finally:
        sys.path.remove(str(package.parent))
        for name in [m for m in sys.modules if m == "chumpy" or m.startswith("chumpy.")]:
            del sys.modules[name]
    return path


class Py2PickleWriter:
    """Writes the byte stream Python 2 + numpy 1.x + chumpy wrote for SMPL's `.pkl` files:
    `numpy.core.multiarray._reconstruct`, py2 `str` (BINSTRING) array data, `chumpy.ch Ch` by
    NEWOBJ + BUILD, `scipy.sparse.csc csc_matrix`, `__builtin__ set`. Only what these files use."""

    def __init__(self):
        self.out = bytearray(b"\x80\x02")  # PROTO 2

    def dumps(self, obj) -> bytes:
        self._save(obj)
        self.out += b"."
        return bytes(self.out)

    def _global(self, module: str, name: str):
        self.out += b"c" + module.encode() + b"\n" + name.encode() + b"\n"

    def _str(self, data: bytes):  # py2 str
        if len(data) < 256:
            self.out += b"U" + bytes([len(data)]) + data
        else:
            self.out += b"T" + struct.pack("<i", len(data)) + data

    def _save(self, obj):
        out = self.out
        if obj is None:
            out += b"N"
        elif obj is True or obj is False:
            out += b"\x88" if obj else b"\x89"
        elif isinstance(obj, int):
            out += b"J" + struct.pack("<i", obj)
        elif isinstance(obj, float):
            out += b"G" + struct.pack(">d", obj)
        elif isinstance(obj, str):
            self._str(obj.encode("latin1"))
        elif isinstance(obj, tuple):
            out += b"("
            for item in obj:
                self._save(item)
            out += b"t"
        elif isinstance(obj, list):
            out += b"]("
            for item in obj:
                self._save(item)
            out += b"e"
        elif isinstance(obj, set):
            self._global("__builtin__", "set")
            self._save(sorted(obj))
            out += b"\x85R"  # TUPLE1 REDUCE
        elif isinstance(obj, dict):
            out += b"}("
            for key, value in obj.items():
                self._save(key)
                self._save(value)
            out += b"u"
        elif isinstance(obj, np.ndarray):
            self._ndarray(obj)
        elif isinstance(obj, np.dtype):
            self._global("numpy", "dtype")
            self._save((obj.str[1:], 0, 1))
            out += b"R"
            self._save((3, obj.str[0] if obj.str[0] != "|" else "|", None, None, None, -1, -1, 0))
            out += b"b"  # BUILD
        elif isinstance(obj, sp.csc_matrix):
            self._global("scipy.sparse.csc", "csc_matrix")
            out += b")\x81"  # EMPTY_TUPLE NEWOBJ
            self._save({"_shape": tuple(int(s) for s in obj.shape), "maxprint": 50,
                        "format": "csc", "data": obj.data, "indices": obj.indices,
                        "indptr": obj.indptr})
            out += b"b"
        elif isinstance(obj, _Py2Ch):
            self._global("chumpy.ch", "Ch")
            out += b")\x81"
            self._save({"x": obj.x, "_dirty_vars": {"x"}, "_itr": None, "_make_dense": False,
                        "_make_sparse": False, "_depends_on_deps": {}})
            out += b"b"
        else:
            raise TypeError(type(obj))

    def _ndarray(self, array: np.ndarray):
        array = np.ascontiguousarray(array)
        self._global("numpy.core.multiarray", "_reconstruct")
        self._global("numpy", "ndarray")
        self._save((0,))
        self._str(b"b")
        self.out += b"\x87R"  # TUPLE3 REDUCE
        self._save((1, tuple(int(s) for s in array.shape)))
        del self.out[-1]  # reopen the tuple: (1, shape, dtype, fortran, data)
        self._save(array.dtype)
        self.out += b"\x89"
        self._str(array.tobytes())
        self.out += b"tb"


class _Py2Ch:
    def __init__(self, x):
        self.x = np.asarray(x, dtype=np.float64)


def write_py2_pickle(path: Path, arrays: dict) -> Path:
    data = {}
    for key, value in arrays.items():
        if key in ("v_template", "shapedirs", "posedirs", "weights"):
            data[key] = _Py2Ch(value)
        elif key == "J_regressor":
            data[key] = sp.csc_matrix(value)
        else:
            data[key] = value
    data["bs_style"] = "lbs"
    path.write_bytes(Py2PickleWriter().dumps(data))
    return path


# ---------------------------------------------------------------------------------------------
# The open model
# ---------------------------------------------------------------------------------------------

def test_open_model_loads_by_default_and_by_name():
    model = load_body_model()
    assert isinstance(model, BodyModel)
    assert model.name == OPEN_MODEL
    assert Path(model.path) == open_model_path()
    assert model.joint_names == SMPL_JOINT_NAMES
    assert model.parents.tolist() == list(SMPL_PARENTS)
    assert model.num_betas == 10 and model.shapedirs.shape[2] == 10
    assert model.posedirs is None  # the open model has no pose correctives
    assert set(LANDMARK_NAMES) <= set(model.landmarks)
    assert model.faces.dtype == np.int64 and model.faces.max() < model.surface_vertex_count
    by_name = load_body_model(OPEN_MODEL)
    assert torch.equal(by_name.v_template, model.v_template)


def test_open_model_display_mesh_is_a_coarser_mesh_of_its_own_vertices():
    model = load_body_model()
    full_ids, full_faces = model.mesh("full")
    ids, faces = model.mesh("display")
    assert np.array_equal(full_ids, np.arange(model.surface_vertex_count))
    assert np.array_equal(full_faces, model.faces)
    assert faces.shape == (8000, 3) and len(ids) == 4018
    assert np.array_equal(np.unique(faces), np.arange(len(ids)))      # every vertex drawn
    assert ids.max() < model.surface_vertex_count                       # skin only
    rest = model.v_template.numpy().astype(np.float64)

    def area(vertices, triangles):
        corners = vertices[triangles]
        normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        return normals, 0.5 * np.linalg.norm(normals, axis=1)

    normals, areas = area(rest[ids], faces)
    assert areas.min() > 0                                               # no degenerate triangle
    full_normals, full_areas = area(rest, model.faces)
    # the same body: nearly the same surface area, and the triangles still face outwards (the
    # winding kept), measured as the area-weighted outward normal on the rest body
    assert abs(areas.sum() / full_areas.sum() - 1) < 0.03, areas.sum() / full_areas.sum()
    centre = rest[full_ids].mean(axis=0)

    def outwards(vertices, triangles, normals):
        return float(np.sum(np.einsum("fi,fi->f", normals, vertices[triangles].mean(1) - centre) > 0)
                     / len(triangles))

    assert outwards(rest[ids], faces, normals) == pytest.approx(
        outwards(rest, model.faces, full_normals), abs=0.03)
    with pytest.raises(ValueError, match="'medium' is not one of display, full"):
        model.mesh("medium")


def test_display_faces_are_optional_and_checked(tmp_path):
    arrays = synthetic_smpl_arrays(seed=21)
    model = load_body_model(write_npz(tmp_path / "plain.npz", arrays))
    assert model.display_faces is None
    ids, faces = model.mesh("display")                   # no display mesh: the full one
    assert np.array_equal(faces, model.faces) and len(ids) == model.num_vertices
    arrays["display_faces"] = arrays["f"][:5].copy()
    model = load_body_model(write_npz(tmp_path / "display.npz", arrays))
    ids, faces = model.mesh("display")
    assert np.array_equal(ids[faces], arrays["f"][:5])
    arrays["display_faces"] = arrays["f"][:5] + len(arrays["v_template"])
    assert "'display_faces' is empty or indexes vertices outside" in _error(
        write_npz(tmp_path / "bad.npz", arrays))


def test_open_model_file_needs_no_pickle():
    with np.load(open_model_path(), allow_pickle=False) as npz:
        for key in npz.files:
            assert npz[key].dtype != object, key


def test_open_model_runs_through_smplx():
    model = load_body_model()
    layer = model.smplx_layer()
    assert isinstance(layer, smplx.SMPL)
    with torch.no_grad():
        out = layer()
    rest = model.v_template[: model.surface_vertex_count]
    assert torch.allclose(out.vertices[0], model.v_template, atol=1e-6)
    height = float(rest[:, 1].max() - rest[:, 1].min())
    assert 1.60 <= height <= 1.80, height


def test_open_model_carries_its_shape_population():
    """The open model's betas come with the population they describe (a Gaussian per age
    band); SMPL-format files without one, like an open model file from before it, load
    with none (their prior stays the unit Gaussian)."""
    model = load_body_model()
    pop = model.shape_population
    assert pop is not None and pop.num_betas == 10
    assert pop.age_bands[0, 0] <= 4.0 and pop.age_bands[-1, 1] >= 90.0
    np.testing.assert_allclose(pop.weights.sum(), 1.0)
    # a marginal for fewer betas
    assert load_body_model(num_betas=4).shape_population.means.shape == (len(pop.weights), 4)
    # adults drawn from it are adults; small children are small
    rng = np.random.default_rng(0)
    adults, kids = pop.sample(rng, 200, ages=(18, 65)), pop.sample(rng, 200, ages=(4, 8))
    assert abs(adults[:, 0].mean()) < 0.15 and kids[:, 0].mean() < -2.5


def test_file_without_shape_population_loads_as_before(tmp_path):
    from mfpm_ros.model.population import ARRAY_NAMES
    with np.load(open_model_path(), allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files if k not in ARRAY_NAMES}
    old = load_body_model(write_npz(tmp_path / "old_open.npz", arrays))
    assert old.shape_population is None
    assert torch.equal(old.v_template, load_body_model().v_template)
    assert load_body_model(write_npz(tmp_path / "s.npz", synthetic_smpl_arrays(seed=1))
                           ).shape_population is None


@pytest.mark.parametrize("change, words", [
    (lambda a: a.pop("shape_prior_weights"), "not 'shape_prior_weights'"),
    (lambda a: a.__setitem__("shape_prior_covariances", -a["shape_prior_covariances"]),
     "not positive definite"),
    (lambda a: a.__setitem__("shape_prior_means", a["shape_prior_means"][:, :4]),
     "expected (11, 4, 4)"),
    (lambda a: a.__setitem__("shape_prior_weights", 0 * a["shape_prior_weights"]),
     "positive numbers"),
    (lambda a: a["shape_prior_means"].__setitem__((0, 0), np.nan), "NaN"),
])
def test_broken_shape_population_is_a_model_file_error(tmp_path, change, words):
    with np.load(open_model_path(), allow_pickle=False) as npz:
        arrays = {k: npz[k].copy() for k in npz.files}
    change(arrays)
    message = _error(write_npz(tmp_path / "bad.npz", arrays))
    assert "shape prior" in message and words in message, message


# ---------------------------------------------------------------------------------------------
# Real-file layouts
# ---------------------------------------------------------------------------------------------

def _assert_matches(model: BodyModel, arrays: dict):
    assert np.allclose(model.v_template.numpy(), arrays["v_template"], atol=1e-6)
    assert np.allclose(model.J_regressor.numpy(), arrays["J_regressor"], atol=1e-6)
    assert np.allclose(model.lbs_weights.numpy(), arrays["weights"], atol=1e-6)
    assert np.allclose(model.shapedirs.numpy(), arrays["shapedirs"][:, :, :10], atol=1e-6)
    posedirs = arrays["posedirs"].reshape(-1, arrays["posedirs"].shape[2]).T
    assert np.allclose(model.posedirs.numpy(), posedirs, atol=1e-6)
    assert model.parents.tolist() == list(SMPL_PARENTS)
    assert np.array_equal(model.faces, arrays["f"].astype(np.int64))


def test_chumpy_pickle_with_sparse_regressor_loads(tmp_path):
    arrays = synthetic_smpl_arrays(seed=1)
    path = write_chumpy_pickle(tmp_path / "SMPL_NEUTRAL.pkl", arrays, tmp_path)
    raw = path.read_bytes()
    assert b"chumpy.ch" in raw and b"scipy.sparse" in raw  # the layout of the official files
    assert "chumpy" not in sys.modules
    model = load_body_model(path)
    _assert_matches(model, arrays)
    assert model.name == "SMPL_NEUTRAL" and model.family == "SMPL"
    assert "chumpy" not in sys.modules  # read without chumpy


def test_python2_byte_stream_loads(tmp_path):
    """The exact opcodes of a Python 2 pickle: numpy.core paths, py2 str data (latin-1)."""
    arrays = synthetic_smpl_arrays(seed=2)
    path = write_py2_pickle(tmp_path / "basicModel_neutral_lbs_10_207_0_v1.0.0.pkl", arrays)
    raw = path.read_bytes()
    assert b"numpy.core.multiarray\n_reconstruct" in raw and b"chumpy.ch\nCh" in raw
    loaded = safe_load_pickle(path)
    assert isinstance(loaded["J_regressor"], sp.csc_matrix)
    assert isinstance(loaded["v_template"], np.ndarray)
    assert loaded["bs_style"] == "lbs"
    _assert_matches(load_body_model(path), arrays)


def test_npz_loads_and_equals_pickle(tmp_path):
    arrays = synthetic_smpl_arrays(seed=3)
    from_npz = load_body_model(write_npz(tmp_path / "SMPL_MALE.npz", arrays))
    from_pkl = load_body_model(write_chumpy_pickle(tmp_path / "SMPL_MALE.pkl", arrays, tmp_path))
    _assert_matches(from_npz, arrays)
    for name in ("v_template", "shapedirs", "posedirs", "J_regressor", "lbs_weights"):
        assert torch.equal(getattr(from_npz, name), getattr(from_pkl, name)), name


def test_smpl_mesh_gets_smplx_landmark_vertices(tmp_path):
    from smplx.vertex_ids import vertex_ids
    ours_to_smplx = {"nose": "nose", "left_eye": "leye", "right_eye": "reye", "left_ear": "lear",
                     "right_ear": "rear", "left_big_toe": "LBigToe", "left_small_toe": "LSmallToe",
                     "left_heel": "LHeel", "right_big_toe": "RBigToe",
                     "right_small_toe": "RSmallToe", "right_heel": "RHeel"}
    for ours, theirs in ours_to_smplx.items():
        assert SMPL_LANDMARK_VERTICES[ours] == vertex_ids["smplh"][theirs]
        assert SMPLX_LANDMARK_VERTICES[ours] == vertex_ids["smplx"][theirs]
    model = load_body_model(write_npz(tmp_path / "SMPL_FEMALE.npz",
                                      synthetic_smpl_arrays(num_vertices=6890, seed=4)))
    assert tuple(model.landmarks) == LANDMARK_NAMES
    assert {n: int(ids[0]) for n, (ids, _) in model.landmarks.items()} == SMPL_LANDMARK_VERTICES
    small = load_body_model(write_npz(tmp_path / "small.npz", synthetic_smpl_arrays(seed=4)))
    assert small.landmarks == {}  # an unknown mesh: no guessed vertex ids


def test_num_betas_and_float64(tmp_path):
    path = write_npz(tmp_path / "m.npz", synthetic_smpl_arrays(seed=5, num_shape=16))
    sixteen = load_body_model(path, num_betas=16)
    assert sixteen.shapedirs.shape[2] == 16
    assert sixteen.smplx_layer().num_betas == 16  # smplx alone would cut it to 10
    assert load_body_model(path, num_betas=300).num_betas == 16
    model = load_body_model(path, dtype=torch.float64)
    assert model.v_template.dtype == torch.float64 and model.parents.dtype == torch.long


@pytest.mark.parametrize("family, hands", [("SMPL-H", (25, 40)), ("SMPL-X", (28, 43))])
def test_smplh_smplx_body_part(tmp_path, family, hands):
    arrays = synthetic_smpl_arrays(num_vertices=800, family=family, seed=6, num_shape=20)
    model = load_body_model(write_npz(tmp_path / f"{family}.npz", arrays))
    assert model.family == family
    j_regressor = arrays["J_regressor"]
    assert np.allclose(model.J_regressor.numpy()[:22], j_regressor[:22], atol=1e-6)
    assert np.allclose(model.J_regressor.numpy()[22:], j_regressor[list(hands)], atol=1e-6)
    weights = model.lbs_weights.numpy()
    assert np.allclose(weights.sum(1), 1.0, atol=1e-5)
    parents = _family_parents(family)
    left = [j for j in range(22, len(parents)) if _reaches(j, 20, parents)]
    right = [j for j in range(22, len(parents)) if _reaches(j, 21, parents)]
    face = [j for j in range(22, len(parents)) if _reaches(j, 15, parents)]
    assert len(left) == len(right) == 15 and len(face) == (3 if family == "SMPL-X" else 0)
    assert np.allclose(weights[:, 22], arrays["weights"][:, left].sum(1), atol=1e-6)
    assert np.allclose(weights[:, 23], arrays["weights"][:, right].sum(1), atol=1e-6)
    assert np.allclose(weights[:, 15], arrays["weights"][:, 15]
                       + arrays["weights"][:, face].sum(1), atol=1e-6)
    posedirs = model.posedirs.numpy().reshape(207, -1, 3)  # rows x vertices x xyz
    assert np.allclose(posedirs[:189], arrays["posedirs"][:, :, :189].transpose(2, 0, 1), atol=1e-6)
    assert not posedirs[189:].any()


def _reaches(joint: int, ancestor: int, parents: list[int]) -> bool:
    while joint >= 0:
        if joint == ancestor:
            return True
        joint = parents[joint] if joint > 0 else -1
    return False


def test_smplh_body_equals_smplx_smplh(tmp_path):
    """Reduced to 24 joints, an SMPL-H file poses its mesh exactly as smplx's own SMPLH does
    when the hands are at rest (the fingers ride on SMPL's hand joint)."""
    arrays = as_float32(synthetic_smpl_arrays(num_vertices=800, family="SMPL-H", seed=7))
    model = load_body_model(write_npz(tmp_path / "smplh.npz", arrays), dtype=torch.float64)
    struct = smplx.utils.Struct(**arrays, hands_componentsl=np.eye(45), hands_componentsr=np.eye(45),
                                hands_meanl=np.zeros(45), hands_meanr=np.zeros(45))
    ids = {k: 0 for k in smplx.vertex_ids.vertex_ids["smplh"]}
    reference = smplx.SMPLH(model_path="", data_struct=struct, use_pca=False, flat_hand_mean=True,
                            dtype=torch.float64, vertex_ids=ids, batch_size=4)
    _assert_same_posed_mesh(model, reference)


def test_smplx_body_equals_smplx_smplx(tmp_path):
    # smplx.SMPLX always selects its own vertex ids (up to 9929): a full-size mesh is needed
    arrays = as_float32(synthetic_smpl_arrays(num_vertices=10475, family="SMPL-X", seed=8,
                                              num_shape=20))
    arrays.update(lmk_faces_idx=np.arange(3), lmk_bary_coords=np.full((3, 3), 1 / 3),
                  hands_componentsl=np.eye(45), hands_componentsr=np.eye(45),
                  hands_meanl=np.zeros(45), hands_meanr=np.zeros(45))
    path = write_npz(tmp_path / "SMPLX_NEUTRAL.npz", arrays)
    model = load_body_model(path, dtype=torch.float64)
    assert {n: int(ids[0]) for n, (ids, _) in model.landmarks.items()} == SMPLX_LANDMARK_VERTICES
    reference = smplx.SMPLX(model_path=str(path), ext="npz", use_pca=False, flat_hand_mean=True,
                            dtype=torch.float64, batch_size=4, num_betas=10)
    _assert_same_posed_mesh(model, reference)


def _assert_same_posed_mesh(model: BodyModel, reference):
    generator = torch.Generator().manual_seed(0)
    betas = torch.randn(4, 10, generator=generator, dtype=torch.float64)
    orient = 0.5 * torch.randn(4, 3, generator=generator, dtype=torch.float64)
    body21 = 0.5 * torch.randn(4, 63, generator=generator, dtype=torch.float64)
    transl = torch.randn(4, 3, generator=generator, dtype=torch.float64)
    ours = model.smplx_layer(batch_size=4)
    with torch.no_grad():
        expected = reference(betas=betas, global_orient=orient, body_pose=body21, transl=transl)
        got = ours(betas=betas, global_orient=orient, transl=transl,
                   body_pose=torch.cat([body21, torch.zeros(4, 6, dtype=torch.float64)], 1))
    assert torch.allclose(got.vertices, expected.vertices, atol=1e-9)
    assert torch.allclose(got.joints[:, :22], expected.joints[:, :22], atol=1e-9)


# ---------------------------------------------------------------------------------------------
# Broken files: one ModelFileError naming the file and the problem
# ---------------------------------------------------------------------------------------------

def _error(path) -> str:
    with pytest.raises(ModelFileError) as info:
        load_body_model(path)
    message = str(info.value)
    assert str(path) in message, message
    return message


def test_missing_file(tmp_path):
    assert "no such model file" in _error(tmp_path / "SMPL_NEUTRAL.pkl")


def test_directory_and_unknown_extension(tmp_path):
    assert "directory" in _error(tmp_path)
    odd = tmp_path / "model.obj"
    odd.write_text("v 0 0 0\n")
    assert "unknown extension" in _error(odd)


@pytest.mark.parametrize("suffix", [".npz", ".pkl"])
def test_zero_length(tmp_path, suffix):
    path = tmp_path / f"empty{suffix}"
    path.write_bytes(b"")
    assert "empty" in _error(path)


@pytest.mark.parametrize("fraction", [0.1, 0.5, 0.9, 0.999])
def test_truncated_npz(tmp_path, fraction):
    full = write_npz(tmp_path / "full.npz", synthetic_smpl_arrays(seed=9))
    data = full.read_bytes()
    path = tmp_path / "cut.npz"
    path.write_bytes(data[: int(len(data) * fraction)])
    assert "truncated or corrupt" in _error(path)


def test_corrupt_npz_member(tmp_path):
    """A flipped byte inside a compressed member: the zip CRC or zlib catches it."""
    full = tmp_path / "full.npz"
    np.savez_compressed(full, **synthetic_smpl_arrays(seed=9))
    data = bytearray(full.read_bytes())
    data[len(data) // 3] ^= 0xFF
    path = tmp_path / "flipped.npz"
    path.write_bytes(bytes(data))
    assert "corrupt" in _error(path)


@pytest.mark.parametrize("fraction", [0.01, 0.3, 0.7, 0.999])
def test_truncated_pickle(tmp_path, fraction):
    full = write_chumpy_pickle(tmp_path / "full.pkl", synthetic_smpl_arrays(seed=10), tmp_path)
    data = full.read_bytes()
    path = tmp_path / "cut.pkl"
    path.write_bytes(data[: int(len(data) * fraction)])
    assert "truncated" in _error(path)


def test_npz_that_is_not_an_archive(tmp_path):
    npy = tmp_path / "array.npz"
    with open(npy, "wb") as f:
        np.save(f, np.zeros(3))
    assert "single .npy array" in _error(npy)
    pickled = tmp_path / "pickled.npz"
    pickled.write_bytes(pickle.dumps({"v_template": np.zeros((3, 3))}))
    assert "not a readable .npz" in _error(pickled)
    text = tmp_path / "text.npz"
    text.write_text("hello")
    _error(text)


def test_not_a_pickle(tmp_path):
    path = tmp_path / "text.pkl"
    path.write_text("this is not a pickle\n")
    _error(path)


@pytest.mark.parametrize("key, value, words", [
    ("v_template", np.zeros((600, 2)), "'v_template' has shape (600, 2)"),
    ("J_regressor", np.full((24, 599), 1 / 599), "'J_regressor' has shape (24, 599)"),
    ("J_regressor", np.full((23, 600), 1 / 600), "23 joints"),
    ("weights", np.full((600, 23), 1 / 23), "'weights' has shape (600, 23)"),
    ("shapedirs", np.zeros((600, 3)), "'shapedirs' has shape (600, 3)"),
    ("posedirs", np.zeros((600, 3, 200)), "'posedirs' has shape (600, 3, 200)"),
    ("kintree_table", np.zeros((3, 24), np.int64), "'kintree_table' has shape (3, 24)"),
    ("f", np.zeros((10, 4), np.int64), "'f' has shape (10, 4)"),
])
def test_wrong_shape(tmp_path, key, value, words):
    arrays = synthetic_smpl_arrays(seed=11)
    arrays[key] = value
    assert words in _error(write_npz(tmp_path / "bad.npz", arrays))


@pytest.mark.parametrize("key, value, words", [
    ("v_template", lambda a: a.astype(np.int32), "'v_template' has dtype int32"),
    ("v_template", lambda a: a.astype(str), "'v_template' has dtype <U"),
    ("f", lambda a: a.astype(np.float32), "'f' has dtype float32"),
    ("kintree_table", lambda a: a.astype(np.float64), "'kintree_table' has dtype float64"),
    ("J_regressor", lambda a: a.astype(np.complex64), "'J_regressor' has dtype complex64"),
])
def test_wrong_dtype(tmp_path, key, value, words):
    arrays = synthetic_smpl_arrays(seed=12)
    arrays[key] = value(arrays[key])
    assert words in _error(write_npz(tmp_path / "bad.npz", arrays))


def test_wrong_dtype_in_pickle(tmp_path):
    arrays = synthetic_smpl_arrays(seed=12)
    arrays["f"] = arrays["f"].astype(np.float64)  # (chumpy arrays are always float64)
    assert "'f' has dtype float64" in _error(
        write_chumpy_pickle(tmp_path / "bad.pkl", arrays, tmp_path))


def test_missing_array_non_finite_and_bad_tree(tmp_path):
    arrays = synthetic_smpl_arrays(seed=13)
    del arrays["J_regressor"]
    assert "missing array(s) J_regressor" in _error(write_npz(tmp_path / "a.npz", arrays))
    arrays = synthetic_smpl_arrays(seed=13)
    arrays["shapedirs"][5, 1, 2] = np.nan
    assert "NaN" in _error(write_npz(tmp_path / "b.npz", arrays))
    arrays = synthetic_smpl_arrays(seed=13)
    arrays["kintree_table"][0, 5] = 7  # a parent after its child
    assert "parents must come before" in _error(write_npz(tmp_path / "c.npz", arrays))
    arrays = synthetic_smpl_arrays(seed=13)
    arrays["kintree_table"][0, 5] = 1  # valid order, not SMPL's tree
    assert "not SMPL's" in _error(write_npz(tmp_path / "d.npz", arrays))
    arrays = synthetic_smpl_arrays(seed=13)
    arrays["f"][0, 0] = 600
    assert "'f' indexes vertices outside" in _error(write_npz(tmp_path / "e.npz", arrays))
    arrays = synthetic_smpl_arrays(seed=13)
    arrays["weights"][0] *= 2
    assert "'weights' rows must sum to 1" in _error(write_npz(tmp_path / "g.npz", arrays))


def test_pickled_object_array_in_npz_is_refused(tmp_path):
    """SMPL-X npz files carry pickled dicts we never read; a *needed* one is refused."""
    arrays = synthetic_smpl_arrays(seed=14)
    np.savez(tmp_path / "extra.npz", **arrays, joint2num=np.array({"pelvis": 0}, dtype=object))
    load_body_model(tmp_path / "extra.npz")  # the unneeded object array is never unpickled
    arrays["v_template"] = np.array(list(arrays["v_template"]), dtype=object)
    np.savez(tmp_path / "bad.npz", **arrays)
    assert "pickled Python object" in _error(tmp_path / "bad.npz")


def test_pickle_that_is_not_a_dict(tmp_path):
    path = tmp_path / "list.pkl"
    path.write_bytes(pickle.dumps([1, 2, 3], protocol=2))
    assert "not a dict" in _error(path)


def test_unsafe_pickle_is_a_model_file_error(tmp_path):
    path = tmp_path / "evil.pkl"
    path.write_bytes(b"\x80\x02cos\nsystem\nU\x04trueR.")
    with pytest.raises(UnsafePickleError, match="os.system"):
        load_body_model(path)
    assert issubclass(UnsafePickleError, ModelFileError)
