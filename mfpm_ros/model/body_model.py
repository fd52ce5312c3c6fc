"""Body models in SMPL's format: the packaged open model, and users' SMPL / SMPL-H / SMPL-X files.

Every model is reduced to SMPL's 24-joint skeleton (joint order, kinematic tree and pose vector
meaning of SMPL), so the fitter, the keypoint maps and the fast forward need to know only one
layout. Files are validated before use and every problem is reported as one
:class:`ModelFileError` naming the file and what is wrong. `.pkl` files go through the
restricted unpickler in :mod:`mfpm_ros.model.safe_pickle` (no chumpy, no pickled code run); `.npz`
files are read with ``allow_pickle=False``.

SMPL-H (52 joints) and SMPL-X (55 joints) files keep their body: joints 0-21 are SMPL's
(pelvis ... right_wrist) in both. SMPL's hand joints 22/23 (left_hand/right_hand) become the
base knuckle of the middle finger (``left_middle1``/``right_middle1``): SMPL's hand joint sits
on the hand's centre line a little beyond the wrist, and the middle finger's first joint is the
SMPL-H/X joint there. Skinning weights of all finger joints of a hand are summed into that
hand joint, so, exactly as on SMPL, rotating joint 22/23 moves the fingers as one block; SMPL-X's
jaw and eye joints are summed into the head. Pose correctives (posedirs) are kept for joints
1-21; the hand joints get none (their SMPL-H/X correctives belong to single finger joints).
"""
from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from .population import ARRAY_NAMES as _POPULATION_ARRAYS
from .population import ShapePopulation, population_from_arrays, population_problem
from .npz_file import read_npz
from .safe_pickle import ModelFileError, UnsafePickleError, safe_load_pickle
from mfpm_ros import DATA_DIR
from mfpm_ros.files import input_file_problem

from .skeleton import NUM_JOINTS, SMPL_JOINT_NAMES, SMPL_PARENTS

if TYPE_CHECKING:  # pragma: no cover
    import smplx

__all__ = [
    "OPEN_MODEL", "BodyModel", "ModelFileError", "UnsafePickleError", "load_body_model",
    "open_model_path", "SMPL_JOINT_NAMES", "SMPL_PARENTS", "LANDMARK_NAMES",
    "SMPL_LANDMARK_VERTICES", "SMPLX_LANDMARK_VERTICES",
]

OPEN_MODEL = "open_body_neutral"
MESH_RESOLUTIONS = ("display", "full")

NUM_POSE_FEATURES = 9 * (NUM_JOINTS - 1)  # 207: (R - I) of joints 1..23, smplx's layout

# The landmark (surface keypoint) names, in the order every model lists them.
LANDMARK_NAMES: tuple[str, ...] = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_big_toe", "left_small_toe", "left_heel", "right_big_toe", "right_small_toe",
    "right_heel",
)
SMPL_VERTEX_COUNT = 6890     # SMPL and SMPL-H share this mesh
SMPLX_VERTEX_COUNT = 10475
# smplx's `vertex_ids.py` tables ('smplh' for the 6890-vertex mesh, 'smplx' for SMPL-X), under
# this project's names; test_body_model checks them against the installed smplx.
SMPL_LANDMARK_VERTICES: dict[str, int] = {
    "nose": 332, "left_eye": 2800, "right_eye": 6260, "left_ear": 583, "right_ear": 4071,
    "left_big_toe": 3216, "left_small_toe": 3226, "left_heel": 3387,
    "right_big_toe": 6617, "right_small_toe": 6624, "right_heel": 6787,
}
SMPLX_LANDMARK_VERTICES: dict[str, int] = {
    "nose": 9120, "left_eye": 9448, "right_eye": 9929, "left_ear": 6, "right_ear": 616,
    "left_big_toe": 5770, "left_small_toe": 5780, "left_heel": 8846,
    "right_big_toe": 8463, "right_small_toe": 8474, "right_heel": 8635,
}
# project landmark name -> smplx's key in vertex_ids (for smplx's VertexJointSelector)
_SMPLX_VERTEX_KEY = {
    "nose": "nose", "left_eye": "leye", "right_eye": "reye", "left_ear": "lear",
    "right_ear": "rear", "left_big_toe": "LBigToe", "left_small_toe": "LSmallToe",
    "left_heel": "LHeel", "right_big_toe": "RBigToe", "right_small_toe": "RSmallToe",
    "right_heel": "RHeel",
}


@dataclass(frozen=True)
class _Family:
    """How a file's skeleton maps onto SMPL's 24 joints."""
    name: str
    num_joints: int
    hand_joints: tuple[int, int]      # file joints that become SMPL's left_hand, right_hand


_FAMILIES = {
    24: _Family("SMPL", 24, (22, 23)),
    52: _Family("SMPL-H", 52, (25, 40)),                       # left/right_middle1
    55: _Family("SMPL-X", 55, (28, 43)),                       # left/right_middle1
}

_REQUIRED = ("v_template", "shapedirs", "J_regressor", "weights", "kintree_table", "f")
_OPTIONAL = ("posedirs", "joint_names", "landmark_names", "landmark_vertex_ids",
             "landmark_vertex_weights", "surface_vertex_count", "display_faces", "model_name",
             *_POPULATION_ARRAYS)


@dataclass(frozen=True, eq=False)
class BodyModel:
    """One body model in SMPL's 24-joint layout. Tensors share dtype and device.

    ``posedirs`` is ``(207, V*3)`` in smplx's layout (rows: the 9 entries of ``R_j - I`` of
    joints 1..23), or None when the model has no pose correctives.
    ``landmarks`` maps a name of :data:`LANDMARK_NAMES` to ``(vertex_ids (N,), weights (N,))``,
    a fixed blend of mesh vertices; the dict order is the model's landmark order.
    ``shape_population``: who the betas describe (the open model's population of all ages, a
    Gaussian mixture over the betas, see :mod:`mfpm_ros.model.population`), or None for files
    without one (SMPL's unit-variance adult betas).
    """
    name: str
    path: str
    v_template: torch.Tensor       # (V,3) metres, rest pose
    shapedirs: torch.Tensor        # (V,3,NB)
    posedirs: torch.Tensor | None  # (207, V*3) or None
    J_regressor: torch.Tensor      # (24,V)
    parents: torch.Tensor          # (24,) long, parents[0] = -1
    lbs_weights: torch.Tensor      # (V,24)
    faces: np.ndarray              # (F,3) int64
    joint_names: tuple[str, ...]
    landmarks: dict[str, tuple[np.ndarray, np.ndarray]]
    num_betas: int
    surface_vertex_count: int = field(default=-1)  # vertices [0, n) are skin; -1 = all
    family: str = "SMPL"                            # the file's family: SMPL, SMPL-H, SMPL-X
    shape_population: ShapePopulation | None = None
    # A coarser mesh for viewers (F',3) int64 over a subset of the skin vertices, or None: the
    # open model's is a quadric decimation of `faces` (open_model_build), a third the size.
    display_faces: np.ndarray | None = None

    @property
    def num_vertices(self) -> int:
        return int(self.v_template.shape[0])

    @property
    def landmark_names(self) -> tuple[str, ...]:
        return tuple(self.landmarks)

    def mesh(self, resolution: str = "full") -> tuple[np.ndarray, np.ndarray]:
        """The mesh to draw: (vertex_ids (M,), faces (F,3) indexing vertex_ids). 'full' is the
        skin (faces over vertices 0..surface-1); 'display' the model's coarser display mesh,
        or the full one for a model without (SMPL's files)."""
        if resolution not in MESH_RESOLUTIONS:
            raise ValueError(f"mesh resolution '{resolution}' is not one of "
                             f"{', '.join(MESH_RESOLUTIONS)}")
        if resolution == "display" and self.display_faces is not None:
            vertex_ids, faces = np.unique(self.display_faces, return_inverse=True)
            return vertex_ids, faces.reshape(-1, 3)
        surface = self.surface_vertex_count if self.surface_vertex_count > 0 else self.num_vertices
        return np.arange(surface), self.faces

    @property
    def dtype(self) -> torch.dtype:
        return self.v_template.dtype

    @property
    def device(self) -> torch.device:
        return self.v_template.device

    def smplx_layer(self, batch_size: int = 1) -> "smplx.SMPL":
        """A real ``smplx.SMPL`` of this model (the reference full forward).

        Built through ``data_struct`` because ``smplx.SMPL`` would otherwise unpickle a path
        with plain ``pickle``. Its ``joints[:, :24]`` are the skeleton; the extra joints smplx
        appends (face, feet, finger tips) are taken from smplx's SMPL/SMPL-X vertex ids, or,
        on other meshes, from this model's landmark vertices (finger tips: vertex 0).
        """
        import smplx
        from smplx.utils import Struct

        num_vertices = self.num_vertices
        posedirs = (torch.zeros(NUM_POSE_FEATURES, num_vertices * 3, dtype=self.dtype)
                    if self.posedirs is None else self.posedirs.detach().cpu())
        shapedirs = self.shapedirs.detach().cpu().numpy()
        if 10 < self.num_betas < 300:
            # smplx keeps only 10 betas when a file has fewer than 300 directions; pad with
            # unused zero directions so it keeps all of ours
            shapedirs = np.concatenate(
                [shapedirs, np.zeros((num_vertices, 3, 300 - self.num_betas), shapedirs.dtype)], 2)
        parents = self.parents.cpu().numpy().astype(np.int64)
        struct = Struct(
            v_template=self.v_template.detach().cpu().numpy(),
            shapedirs=shapedirs,
            # smplx reads (V,3,P) and reshapes it to (P, V*3): undo that here
            posedirs=posedirs.numpy().T.reshape(num_vertices, 3, NUM_POSE_FEATURES),
            J_regressor=self.J_regressor.detach().cpu().numpy(),
            kintree_table=np.stack([parents, np.arange(NUM_JOINTS)]),
            weights=self.lbs_weights.detach().cpu().numpy(),
            f=self.faces,
        )
        with contextlib.redirect_stdout(io.StringIO()):  # its "only 10 shape coefficients" note
            layer = smplx.SMPL(model_path="", data_struct=struct, num_betas=self.num_betas,
                               batch_size=batch_size, dtype=self.dtype,
                               vertex_ids=self._smplx_vertex_ids())
        # smplx passes every array through float32 (smplx.utils.to_np); put the exact values
        # back so the layer is this model to the last bit, in float64 as well
        layer.v_template = self.v_template.detach().cpu().clone()
        layer.shapedirs = self.shapedirs.detach().cpu().clone()
        layer.posedirs = posedirs.clone()
        layer.J_regressor = self.J_regressor.detach().cpu().clone()
        layer.lbs_weights = self.lbs_weights.detach().cpu().clone()
        return layer.to(self.device)

    def _smplx_vertex_ids(self) -> dict[str, int] | None:
        if self.num_vertices == SMPL_VERTEX_COUNT:
            return None  # smplx's default ('smplh' table)
        if self.num_vertices == SMPLX_VERTEX_COUNT:
            from smplx.vertex_ids import vertex_ids
            return dict(vertex_ids["smplx"])
        ids = {f"{side}{tip}": 0 for side in "lr"
               for tip in ("thumb", "index", "middle", "ring", "pinky")}
        for name, key in _SMPLX_VERTEX_KEY.items():
            if name in self.landmarks:
                vertex_ids, weights = self.landmarks[name]
                ids[key] = int(vertex_ids[int(np.argmax(weights))])
            else:
                ids[key] = 0
        return ids


def open_model_path() -> Path:
    """The packaged open model file (it may not exist in a source tree before `make open-model`)."""
    return DATA_DIR / f"{OPEN_MODEL}.npz"


def load_body_model(path_or_name: str | Path | None = None, *, num_betas: int = 10,
                    dtype: torch.dtype = torch.float32, device: str | torch.device = "cpu"
                    ) -> BodyModel:
    """Load a body model: None or ``"open_body_neutral"`` is the packaged open model; otherwise
    a path to an SMPL, SMPL-H or SMPL-X ``.npz`` or ``.pkl`` file (its body part).

    ``num_betas``: shape directions kept (fewer if the file has fewer).
    Raises :class:`ModelFileError` (one, naming the file and the problem) for a missing, empty,
    truncated or corrupt file, an unknown extension, a missing array, a wrong shape or dtype,
    non-finite values or a kinematic tree that is not SMPL's.
    """
    if num_betas < 1:
        raise ValueError(f"num_betas must be >= 1, got {num_betas}")
    if path_or_name is None or str(path_or_name) == OPEN_MODEL:
        path = open_model_path()
    else:
        path = Path(path_or_name).expanduser()
    arrays = _read_arrays(path)
    return _build_model(arrays, path, num_betas=num_betas, dtype=dtype, device=device)


# --- reading -------------------------------------------------------------------------------

def _read_arrays(path: Path) -> dict[str, Any]:
    problem = input_file_problem(path, "model file")
    if problem:
        raise ModelFileError(f"{path}: {problem}")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return _read_npz(path)
    if suffix == ".pkl":
        return safe_load_pickle(path)
    raise ModelFileError(f"{path}: unknown extension {path.suffix!r}; expected .npz or .pkl")


def _read_npz(path: Path) -> dict[str, Any]:
    # allow_pickle=False: an npz member that is a pickled object array (SMPL-X files carry a
    # few we do not need) is never unpickled; reading one we need fails
    return read_npz(path, (*_REQUIRED, *_OPTIONAL))


# --- validation ----------------------------------------------------------------------------

def _dense(value: Any, path: Path, key: str) -> np.ndarray:
    if hasattr(value, "toarray") and "scipy.sparse" in type(value).__module__:
        value = value.toarray()
    if not isinstance(value, np.ndarray):
        raise ModelFileError(f"{path}: {key!r} is a {type(value).__name__}, not an array")
    return value


def _float_array(arrays: dict, key: str, path: Path, ndim: int) -> np.ndarray:
    value = _dense(arrays[key], path, key)
    if value.dtype.kind != "f":
        raise ModelFileError(f"{path}: {key!r} has dtype {value.dtype}, expected floating point")
    if value.ndim != ndim:
        raise ModelFileError(f"{path}: {key!r} has shape {value.shape}, expected {ndim} dims")
    value = value.astype(np.float64)
    if not np.isfinite(value).all():
        raise ModelFileError(f"{path}: {key!r} contains NaN or infinite values")
    return value


def _int_array(arrays: dict, key: str, path: Path, ndim: int) -> np.ndarray:
    value = _dense(arrays[key], path, key)
    if value.dtype.kind not in "iu":
        raise ModelFileError(f"{path}: {key!r} has dtype {value.dtype}, expected integers")
    if value.ndim != ndim:
        raise ModelFileError(f"{path}: {key!r} has shape {value.shape}, expected {ndim} dims")
    return value.astype(np.int64)


def _expect_shape(value: np.ndarray, shape: tuple, key: str, path: Path) -> None:
    if value.shape != shape:
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ModelFileError(f"{path}: {key!r} has shape {value.shape}, expected {want}")


def _check_parents(kintree: np.ndarray, num_joints: int, path: Path) -> np.ndarray:
    _expect_shape(kintree, (2, num_joints), "kintree_table", path)
    parents = kintree[0].copy()
    if parents[0] not in (-1, 2**32 - 1):
        raise ModelFileError(f"{path}: kintree_table root parent is {parents[0]}, expected -1 "
                             "(or 4294967295)")
    parents[0] = -1
    if not np.array_equal(kintree[1], np.arange(num_joints)):
        raise ModelFileError(f"{path}: kintree_table row 1 is not 0..{num_joints - 1}")
    bad = [j for j in range(1, num_joints) if not 0 <= parents[j] < j]
    if bad:
        raise ModelFileError(f"{path}: kintree_table parent of joint {bad[0]} is "
                             f"{parents[bad[0]]}; parents must come before their children")
    if tuple(parents[:22]) != SMPL_PARENTS[:22]:
        raise ModelFileError(f"{path}: kinematic tree of the body joints is not SMPL's "
                             f"(parents {parents[:22].tolist()})")
    return parents


def _check_rows_sum_to_one(value: np.ndarray, key: str, path: Path, axis: int) -> None:
    if (value < -1e-6).any():
        raise ModelFileError(f"{path}: {key!r} has negative entries")
    sums = value.sum(axis=axis)
    worst = float(np.abs(sums - 1.0).max())
    if worst > 1e-3:
        raise ModelFileError(f"{path}: {key!r} rows must sum to 1 (off by up to {worst:.3g})")


def _text(value: Any) -> str:
    return str(value.item() if isinstance(value, np.ndarray) else value)


def _build_model(arrays: dict, path: Path, *, num_betas: int, dtype: torch.dtype,
                 device) -> BodyModel:
    missing = [k for k in _REQUIRED if k not in arrays]
    if missing:
        raise ModelFileError(f"{path}: missing array(s) {', '.join(missing)} (an SMPL-format "
                             f"file needs {', '.join(_REQUIRED)})")
    v_template = _float_array(arrays, "v_template", path, 2)
    num_vertices = v_template.shape[0]
    _expect_shape(v_template, (num_vertices, 3), "v_template", path)
    if num_vertices < 4:
        raise ModelFileError(f"{path}: 'v_template' has only {num_vertices} vertices")

    j_regressor = _float_array(arrays, "J_regressor", path, 2)
    num_joints = j_regressor.shape[0]
    family = _FAMILIES.get(num_joints)
    if family is None:
        raise ModelFileError(f"{path}: 'J_regressor' has shape {j_regressor.shape}: "
                             f"{num_joints} joints, expected 24 (SMPL), 52 (SMPL-H) or 55 (SMPL-X)")
    _expect_shape(j_regressor, (num_joints, num_vertices), "J_regressor", path)
    _check_rows_sum_to_one(j_regressor, "J_regressor", path, axis=1)

    shapedirs = _float_array(arrays, "shapedirs", path, 3)
    _expect_shape(shapedirs, (num_vertices, 3, shapedirs.shape[2]), "shapedirs", path)
    available = shapedirs.shape[2]
    if family.name == "SMPL-X":
        # SMPL-X appends expression directions: 300 shape + 100 expression in full files,
        # 10 + 10 in the reduced ones (smplx's reading of the same arrays)
        available = 300 if available >= 400 else min(available, 10)
    if available < 1:
        raise ModelFileError(f"{path}: 'shapedirs' has no shape directions")
    used_betas = min(num_betas, available)
    shapedirs = shapedirs[:, :, :used_betas]

    weights = _float_array(arrays, "weights", path, 2)
    _expect_shape(weights, (num_vertices, num_joints), "weights", path)
    _check_rows_sum_to_one(weights, "weights", path, axis=1)

    parents_file = _check_parents(_int_array(arrays, "kintree_table", path, 2), num_joints, path)

    faces = _int_array(arrays, "f", path, 2)
    _expect_shape(faces, (faces.shape[0], 3), "f", path)
    if faces.size and (faces.min() < 0 or faces.max() >= num_vertices):
        raise ModelFileError(f"{path}: 'f' indexes vertices outside 0..{num_vertices - 1}")

    posedirs_file = None
    if "posedirs" in arrays:
        posedirs_file = _float_array(arrays, "posedirs", path, 3)
        _expect_shape(posedirs_file, (num_vertices, 3, 9 * (num_joints - 1)), "posedirs", path)

    # --- reduce SMPL-H / SMPL-X to SMPL's 24 joints ---
    j_regressor, weights, parents, posedirs = _to_smpl_skeleton(
        family, j_regressor, weights, parents_file, posedirs_file, path)

    landmarks = _landmarks(arrays, num_vertices, path)
    problem = population_problem(arrays)
    if problem is None and _POPULATION_ARRAYS[0] in arrays \
            and arrays[_POPULATION_ARRAYS[0]].shape[1] != available:
        problem = (f"'shape_prior_means' is over {arrays[_POPULATION_ARRAYS[0]].shape[1]} betas "
                   f"but 'shapedirs' has {available}")
    if problem:
        raise ModelFileError(f"{path}: shape prior: {problem}")
    joint_names = SMPL_JOINT_NAMES
    if "joint_names" in arrays:
        names = tuple(str(n) for n in np.asarray(arrays["joint_names"]).reshape(-1))
        if family.num_joints == NUM_JOINTS and names != SMPL_JOINT_NAMES:
            raise ModelFileError(f"{path}: 'joint_names' are not SMPL's joint names in order")
    surface = int(_text(arrays["surface_vertex_count"])) if "surface_vertex_count" in arrays \
        else num_vertices
    if not 0 < surface <= num_vertices:
        raise ModelFileError(f"{path}: 'surface_vertex_count' {surface} is not in 1..{num_vertices}")
    display_faces = None
    if "display_faces" in arrays:
        display_faces = _int_array(arrays, "display_faces", path, 2)
        _expect_shape(display_faces, (display_faces.shape[0], 3), "display_faces", path)
        if not display_faces.size or display_faces.min() < 0 or display_faces.max() >= surface:
            raise ModelFileError(f"{path}: 'display_faces' is empty or indexes vertices outside "
                                 f"the skin vertices 0..{surface - 1}")
    name = _text(arrays["model_name"]) if "model_name" in arrays else path.stem

    def tensor(value: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(value), dtype=dtype, device=device)

    return BodyModel(
        name=name,
        path=str(path.resolve()),
        v_template=tensor(v_template),
        shapedirs=tensor(shapedirs),
        posedirs=None if posedirs is None else tensor(posedirs),
        J_regressor=tensor(j_regressor),
        parents=torch.as_tensor(parents, dtype=torch.long, device=device),
        lbs_weights=tensor(weights),
        faces=faces,
        joint_names=joint_names,
        landmarks=landmarks,
        num_betas=used_betas,
        surface_vertex_count=surface,
        family=family.name,
        shape_population=population_from_arrays(arrays, used_betas),
        display_faces=display_faces,
    )


def _to_smpl_skeleton(family: _Family, j_regressor, weights, parents_file, posedirs_file, path):
    """(J,V) regressor, (V,J) weights, (J,) parents, (V,3,9(J-1)) posedirs of a SMPL/SMPL-H/
    SMPL-X file -> SMPL's (24,V), (V,24), (24,), (207, V*3) or None."""
    num_vertices = weights.shape[0]
    if family.num_joints == NUM_JOINTS:
        if tuple(parents_file) != SMPL_PARENTS:
            raise ModelFileError(f"{path}: kinematic tree is not SMPL's "
                                 f"(parents {parents_file.tolist()})")
        target = np.arange(NUM_JOINTS)
        rows = np.arange(NUM_JOINTS)
    else:
        left, right = family.hand_joints
        if parents_file[left] != 20 or parents_file[right] != 21:
            raise ModelFileError(f"{path}: {family.name}-sized file whose joints {left}/{right} "
                                 "are not children of the wrists; not an SMPL-H/SMPL-X layout")
        # each file joint -> the SMPL joint whose weights absorb it: a finger joint -> that
        # side's hand joint (22/23), a face joint (jaw, eyes) -> its body ancestor (head)
        target = np.empty(family.num_joints, dtype=np.int64)
        for joint in range(family.num_joints):
            if joint < 22:
                target[joint] = joint
                continue
            ancestor = joint
            while ancestor >= 22:
                ancestor = parents_file[ancestor]
            target[joint] = {20: 22, 21: 23}.get(int(ancestor), int(ancestor))
        rows = np.array([*range(22), left, right])
    fold = np.zeros((family.num_joints, NUM_JOINTS))
    fold[np.arange(family.num_joints), target] = 1.0
    j_regressor_body = j_regressor[rows]
    weights_body = weights @ fold
    posedirs = None
    if posedirs_file is not None and np.any(posedirs_file):
        # pose-feature rows 9(j-1)..9j belong to joint j; keep joints 1..21 (1..23 for SMPL)
        kept = NUM_POSE_FEATURES if family.num_joints == NUM_JOINTS else 9 * 21
        body = np.zeros((num_vertices, 3, NUM_POSE_FEATURES))
        body[:, :, :kept] = posedirs_file[:, :, :kept]
        posedirs = body.reshape(num_vertices * 3, NUM_POSE_FEATURES).T
    return j_regressor_body, weights_body, np.array(SMPL_PARENTS), posedirs


def _landmarks(arrays: dict, num_vertices: int, path: Path
               ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Landmarks from the file's own arrays (the open model), else smplx's vertex ids for the
    SMPL / SMPL-X meshes, else none."""
    if "landmark_names" in arrays:
        for key in ("landmark_vertex_ids", "landmark_vertex_weights"):
            if key not in arrays:
                raise ModelFileError(f"{path}: has 'landmark_names' but no {key!r}")
        names = [str(n) for n in np.asarray(arrays["landmark_names"]).reshape(-1)]
        ids = _int_array(arrays, "landmark_vertex_ids", path, 2)
        weights = _float_array(arrays, "landmark_vertex_weights", path, 2)
        _expect_shape(ids, (len(names), ids.shape[1]), "landmark_vertex_ids", path)
        _expect_shape(weights, ids.shape, "landmark_vertex_weights", path)
        if ids.size and (ids.min() < 0 or ids.max() >= num_vertices):
            raise ModelFileError(f"{path}: 'landmark_vertex_ids' outside 0..{num_vertices - 1}")
        _check_rows_sum_to_one(weights, "landmark_vertex_weights", path, axis=1)
        if len(set(names)) != len(names):
            raise ModelFileError(f"{path}: 'landmark_names' has duplicates")
        out = {}
        for name, row_ids, row_weights in zip(names, ids, weights):
            keep = row_weights > 0  # drop the zero-weight padding
            out[name] = (row_ids[keep].copy(), row_weights[keep].copy())
        return out
    table = {SMPL_VERTEX_COUNT: SMPL_LANDMARK_VERTICES,
             SMPLX_VERTEX_COUNT: SMPLX_LANDMARK_VERTICES}.get(num_vertices)
    if table is None:
        return {}
    return {name: (np.array([table[name]], dtype=np.int64), np.array([1.0]))
            for name in LANDMARK_NAMES}
