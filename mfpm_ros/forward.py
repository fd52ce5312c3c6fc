"""A fast, batched, differentiable SMPL forward that returns only what fitting needs.

Fitting compares the model's 24 joints and a handful of surface landmarks (nose, eyes, ears,
toes, heels) with 2D keypoints. smplx's full forward skins every vertex (6,890 for SMPL, about
13,000 for the open model) and multiplies 207 pose correctives into all of them, on every
evaluation. Here:

* the rest joints are a precomputed linear map of beta
  (``J = J_regressor @ v_template + (J_regressor @ shapedirs) . beta``), and so are the bone
  offsets ``J_j - J_parent(j)``: one ``addmm`` gives both;
* the kinematic chain is composed level by level (all joints of one tree depth in one batched
  matmul of 3x4 affine transforms), 8 small matmuls for SMPL instead of 23 in a per-joint loop;
* only the landmark vertices are skinned: their shaped (and pose-corrected) rest positions are
  again linear in beta (and in the pose feature), then linear blend skinning of those few
  vertices only.

The result equals smplx's full forward (same joints, same landmark vertices) to float rounding;
``test/test_forward.py`` checks 1e-5 m. ``python -m mfpm_ros.forward --bench`` prints timings.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np
import torch
from torch import Tensor

from .body_model import NUM_JOINTS, BodyModel

__all__ = ["ForwardOutput", "KeypointForward", "axis_angle_to_matrix", "kinematic_levels",
           "benchmark"]


class ForwardOutput(NamedTuple):
    joints: Tensor     # (B,24,3) posed joints, metres, transl applied
    landmarks: Tensor  # (B,L,3) posed landmark points, in KeypointForward.landmark_names order
    rotations: Tensor  # (B,24,3,3) global (world) rotation of each joint


# skew(r) = r @ _SKEW_BASIS viewed as 3x3: [[0,-z,y],[z,0,-x],[-y,x,0]] (one matmul, no stack)
_SKEW_BASIS = np.zeros((3, 9))
_SKEW_BASIS[2, 1], _SKEW_BASIS[1, 2] = -1.0, 1.0
_SKEW_BASIS[2, 3], _SKEW_BASIS[0, 5] = 1.0, -1.0
_SKEW_BASIS[1, 6], _SKEW_BASIS[0, 7] = -1.0, 1.0


def axis_angle_to_matrix(axis_angle: Tensor, skew_basis: Tensor | None = None) -> Tensor:
    """Rodrigues: (...,3) axis-angle -> (...,3,3) rotation matrices.

    ``R = I + sin(t)/t K + (1-cos t)/t^2 K^2`` with ``K = skew(r)`` of the *unnormalised*
    vector, so no division by the angle appears. Both coefficients are written with
    ``torch.sinc`` (``(1-cos t)/t^2 = sinc(t/2)^2 / 2``), finite with finite gradients at
    ``t = 0``, where fitting often starts.
    """
    if skew_basis is None:
        skew_basis = torch.as_tensor(_SKEW_BASIS, dtype=axis_angle.dtype, device=axis_angle.device)
    angle = torch.linalg.vector_norm(axis_angle, dim=-1, keepdim=True).unsqueeze(-1)  # (...,1,1)
    sin_term = torch.sinc(angle / math.pi)                 # sin(t)/t
    half = torch.sinc(angle / (2.0 * math.pi))             # sin(t/2)/(t/2)
    cos_term = 0.5 * half * half                           # (1-cos t)/t^2
    skew = (axis_angle @ skew_basis).unflatten(-1, (3, 3))  # (...,3,3)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device)
    return eye + sin_term * skew + cos_term * (skew @ skew)


def kinematic_levels(parents: Sequence[int]) -> tuple[list[int], list[tuple[int, int, list[int]]]]:
    """Order joints by tree depth for level-by-level chain composition.

    Returns ``order`` (joint ids, depth-major, by id within a depth) and, per depth >= 1,
    ``(start, end, parent_slots)``: the joints ``order[start:end]`` and, for each, the position
    of its parent within the previous depth's block. The parent of a depth-d joint always has
    depth d-1, so each level needs only the level before it.
    """
    depth = [0] * len(parents)
    for joint in range(1, len(parents)):
        if not 0 <= parents[joint] < joint:
            raise ValueError("parents must precede their children")
        depth[joint] = depth[parents[joint]] + 1
    order = sorted(range(len(parents)), key=lambda j: (depth[j], j))
    position = {joint: i for i, joint in enumerate(order)}
    level_start: dict[int, int] = {}
    for i, joint in enumerate(order):
        level_start.setdefault(depth[joint], i)
    levels = []
    for d in range(1, max(depth) + 1):
        start, end = level_start[d], level_start.get(d + 1, len(order))
        slots = [position[parents[order[i]]] - level_start[d - 1] for i in range(start, end)]
        levels.append((start, end, slots))
    return order, levels


class KeypointForward(torch.nn.Module):
    """Joints, landmark points and global joint rotations of a body model, batched and
    differentiable; the full mesh on demand (:meth:`vertices`).

    ``landmark_names``: which of the model's landmarks to produce, in this order (default: all,
    in the model's order).
    """

    def __init__(self, model: BodyModel, landmark_names: Sequence[str] | None = None):
        super().__init__()
        dtype, device = model.dtype, model.device
        names = tuple(model.landmarks) if landmark_names is None else tuple(landmark_names)
        unknown = [n for n in names if n not in model.landmarks]
        if unknown:
            raise KeyError(f"model {model.name!r} has no landmark(s) {unknown}; it has "
                           f"{list(model.landmarks)}")
        self.landmark_names: tuple[str, ...] = names
        self.num_betas = model.num_betas
        self.model_name = model.name

        parents = [int(p) for p in model.parents.tolist()]
        order, levels = kinematic_levels(parents)
        self._identity_order = order == list(range(len(order)))
        self._levels = [(s, e, self._parent_selector(slots)) for s, e, slots in levels]
        for i, (_, _, selector) in enumerate(self._levels):
            if isinstance(selector, np.ndarray):
                self.register_buffer(f"_level_slots_{i}", torch.as_tensor(selector, device=device),
                                     persistent=False)

        def buffer(name: str, value) -> None:
            self.register_buffer(name, torch.as_tensor(value, dtype=dtype, device=device),
                                 persistent=False)

        # --- shape -> rest joints and bone offsets, both linear in beta (float64 precompute)
        j_regressor = model.J_regressor.detach().double().cpu()
        v_template = model.v_template.detach().double().cpu()
        shapedirs = model.shapedirs.detach().double().cpu()            # (V,3,NB)
        joints_template = j_regressor @ v_template                      # (24,3)
        joints_dirs = torch.einsum("jv,vcb->bjc", j_regressor, shapedirs)  # (NB,24,3)
        # in chain order; bone offset = J - J_parent, the root's "offset" is its position
        to_parent = torch.zeros(NUM_JOINTS, NUM_JOINTS, dtype=torch.float64)
        for i, joint in enumerate(order):
            if parents[joint] >= 0:
                to_parent[i, order.index(parents[joint])] = 1.0
        offsets = torch.eye(NUM_JOINTS, dtype=torch.float64) - to_parent   # (24,24)
        jt, jd = joints_template[order], joints_dirs[:, order]
        buffer("_shape_template", torch.cat([jt, offsets @ jt]).reshape(-1))        # (2*24*3,)
        buffer("_shape_dirs", torch.cat([jd, offsets @ jd], dim=1).reshape(self.num_betas, -1))
        order_t = torch.as_tensor(order, dtype=torch.long, device=device)
        self.register_buffer("_order", order_t, persistent=False)
        self.register_buffer("_inverse_order", torch.argsort(order_t), persistent=False)
        buffer("_skew_basis", _SKEW_BASIS)
        buffer("_bottom_row", torch.tensor([0.0, 0.0, 0.0, 1.0]).view(1, 1, 1, 4))
        self._has_posedirs = model.posedirs is not None

        # --- landmark vertices: unique ids, their rest data, the landmark blend matrix
        ids = sorted({int(v) for n in names for v in model.landmarks[n][0]})
        slot = {v: i for i, v in enumerate(ids)}
        blend = torch.zeros(len(names), len(ids), dtype=torch.float64)
        for row, name in enumerate(names):
            for v, w in zip(*model.landmarks[name]):
                blend[row, slot[int(v)]] += float(w)
        ids_t = torch.as_tensor(ids, dtype=torch.long)
        buffer("_landmark_blend", blend)                                    # (L,M)
        rest, dirs, weights = self._vertex_data(model, ids_t, order)
        buffer("_landmark_rest", rest)          # (M*3,)
        buffer("_landmark_dirs", dirs)          # (NB [+207], M*3)
        buffer("_landmark_weights", weights)    # (M,24), chain order
        self._num_landmark_vertices = len(ids)
        self._model = model  # for vertices(); not a buffer (the mesh data stays in the model)
        self._mesh_cache = None

    @staticmethod
    def _parent_selector(slots: list[int]):
        """A level's parents as the cheapest selection of the previous level: a contiguous
        range (a view), one shared parent (broadcast), or an index list."""
        if len(set(slots)) == 1:
            return slice(slots[0], slots[0] + 1)
        if slots == list(range(slots[0], slots[0] + len(slots))):
            return slice(slots[0], slots[0] + len(slots))
        return np.asarray(slots, dtype=np.int64)

    def _vertex_data(self, model: BodyModel, ids: Tensor, order: list[int]):
        """Rest positions (M*3,), [shape; pose] directions (NB[+207], M*3) and chain-order
        skinning weights (M,24) of the vertices ``ids``, in float64."""
        rest = model.v_template.detach().double().cpu()[ids].reshape(-1)
        dirs = model.shapedirs.detach().double().cpu()[ids]                  # (M,3,NB)
        dirs = dirs.permute(2, 0, 1).reshape(model.num_betas, -1)           # (NB, M*3)
        if model.posedirs is not None:
            columns = (ids[:, None] * 3 + torch.arange(3)).reshape(-1)     # x,y,z of each vertex
            dirs = torch.cat([dirs, model.posedirs.detach().double().cpu()[:, columns]])
        weights = model.lbs_weights.detach().double().cpu()[ids][:, order]
        return rest, dirs, weights

    # --- the forward ------------------------------------------------------------------------

    def _pose(self, betas: Tensor, global_orient: Tensor, body_pose: Tensor):
        """Shared by forward() and vertices(): chain-order world transforms (B,24,3,4), rest
        joints (B,24,3), joint-order local rotations (B,24,3,3) and the (B, NB[+207]) linear
        coefficients of the vertex rest positions."""
        batch = body_pose.shape[0]
        if betas.shape[0] != batch:
            betas = betas.expand(batch, -1)
        pose = torch.cat([global_orient, body_pose], dim=1).view(batch, NUM_JOINTS, 3)
        local_rot = axis_angle_to_matrix(pose, self._skew_basis)          # (B,24,3,3) joint order
        shape = torch.addmm(self._shape_template, betas, self._shape_dirs)  # (B, 2*24*3)
        rest_joints, bone_offsets = shape.view(batch, 2, NUM_JOINTS, 3).unbind(1)
        chain_rot = local_rot if self._identity_order else local_rot[:, self._order]
        local = torch.cat([chain_rot, bone_offsets.unsqueeze(-1)], dim=-1)  # (B,24,3,4)
        local_h = torch.cat([local, self._bottom_row.expand(batch, NUM_JOINTS, 1, 4)], dim=-2)
        # root: world = local (its offset is its rest position); each level: parent @ local
        level_world = [local[:, 0:1]]
        for i, (start, end, selector) in enumerate(self._levels):
            previous = level_world[-1]
            if isinstance(selector, slice):
                parent = previous[:, selector]
            else:
                parent = previous.index_select(1, getattr(self, f"_level_slots_{i}"))
            level_world.append(parent @ local_h[:, start:end])            # (B,n,3,4)
        world = torch.cat(level_world, dim=1)                              # (B,24,3,4)
        coefficients = betas
        if self._has_posedirs:
            eye = torch.eye(3, dtype=pose.dtype, device=pose.device)
            pose_feature = (local_rot[:, 1:] - eye).reshape(batch, -1)    # (B,207) joint order
            coefficients = torch.cat([betas, pose_feature], dim=1)
        return world, rest_joints, coefficients

    @staticmethod
    def _skin(world: Tensor, rest_joints: Tensor, weights: Tensor, rest_points: Tensor) -> Tensor:
        """Linear blend skinning of (B,N,3) rest points with (N,24) weights (chain order)."""
        rotation, position = world[..., :3], world[..., 3:]                # (B,24,3,3), (B,24,3,1)
        # joint j moves a rest point x to R_j (x - J_j) + p_j = R_j x + (p_j - R_j J_j)
        shift = position - rotation @ rest_joints.unsqueeze(-1)           # (B,24,3,1)
        transforms = torch.cat([rotation, shift], dim=-1).flatten(2)      # (B,24,12)
        blended = (weights @ transforms).unflatten(-1, (3, 4))            # (B,N,3,4)
        return (blended[..., :3] @ rest_points.unsqueeze(-1)).squeeze(-1) + blended[..., 3]

    def forward(self, betas: Tensor, global_orient: Tensor, body_pose: Tensor,
                transl: Tensor) -> ForwardOutput:
        """betas (B,NB) or (1,NB), global_orient (B,3), body_pose (B,69), transl (B,3)."""
        batch = body_pose.shape[0]
        world, rest_joints, coefficients = self._pose(betas, global_orient, body_pose)
        if not self._identity_order:
            world_joint_order = world[:, self._inverse_order]
        else:
            world_joint_order = world
        rotations = world_joint_order[..., :3]
        joints = world_joint_order[..., 3] + transl.unsqueeze(1)
        if self._num_landmark_vertices:
            rest_points = torch.addmm(self._landmark_rest, coefficients, self._landmark_dirs)
            points = self._skin(world, rest_joints, self._landmark_weights,
                                rest_points.view(batch, -1, 3))            # (B,M,3)
            landmarks = self._landmark_blend @ points + transl.unsqueeze(1)
        else:
            landmarks = joints.new_zeros(batch, 0, 3)
        return ForwardOutput(joints, landmarks, rotations)

    def vertices(self, betas: Tensor, global_orient: Tensor, body_pose: Tensor,
                 transl: Tensor) -> Tensor:
        """The full posed mesh (B,V,3), same conventions as forward()."""
        if self._mesh_cache is None:
            model = self._model
            order = self._order.tolist()
            dirs = model.shapedirs.permute(2, 0, 1).reshape(model.num_betas, -1)
            if model.posedirs is not None:
                dirs = torch.cat([dirs, model.posedirs])
            self._mesh_cache = (model.v_template.reshape(-1), dirs,
                                model.lbs_weights[:, order].contiguous())
        rest_flat, dirs, weights = self._mesh_cache
        batch = body_pose.shape[0]
        world, rest_joints, coefficients = self._pose(betas, global_orient, body_pose)
        rest_points = torch.addmm(rest_flat, coefficients, dirs).view(batch, -1, 3)
        return self._skin(world, rest_joints, weights, rest_points) + transl.unsqueeze(1)


# --- benchmark -----------------------------------------------------------------------------

def _time_ms(fn, repeats: int) -> float:
    import time
    for _ in range(max(3, repeats // 10)):
        fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats * 1e3


def benchmark(model: BodyModel, batch_sizes=(1, 10), threads: int = 2, repeats: int = 200
              ) -> list[dict]:
    """Time smplx's full SMPL forward against KeypointForward (forward, forward+backward)."""
    torch.set_num_threads(threads)
    fast = KeypointForward(model)
    rows = []
    for batch in batch_sizes:
        layer = model.smplx_layer(batch_size=batch)
        generator = torch.Generator().manual_seed(0)

        def params():
            return [(0.3 * torch.randn(batch, n, generator=generator, dtype=model.dtype)
                     ).requires_grad_() for n in (model.num_betas, 3, 69, 3)]

        betas, orient, pose, transl = params()

        def smplx_forward():
            with torch.no_grad():
                layer(betas=betas, global_orient=orient, body_pose=pose, transl=transl)

        def smplx_backward():
            out = layer(betas=betas, global_orient=orient, body_pose=pose, transl=transl)
            (out.joints[:, :24].square().sum() + out.vertices[:, :1].sum()).backward()

        def fast_forward():
            with torch.no_grad():
                fast(betas, orient, pose, transl)

        def fast_backward():
            out = fast(betas, orient, pose, transl)
            (out.joints.square().sum() + out.landmarks.sum()).backward()

        rows.append({
            "batch": batch, "threads": threads, "vertices": model.num_vertices,
            "smplx_forward_ms": _time_ms(smplx_forward, repeats),
            "smplx_forward_backward_ms": _time_ms(smplx_backward, repeats),
            "fast_forward_ms": _time_ms(fast_forward, repeats),
            "fast_forward_backward_ms": _time_ms(fast_backward, repeats),
        })
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    from .body_model import load_body_model

    parser = argparse.ArgumentParser(prog="python -m mfpm_ros.forward",
                                     description="Fast keypoint forward of a body model.")
    parser.add_argument("--bench", action="store_true", help="time smplx vs the fast forward")
    parser.add_argument("--model", default=None, help="model file (default: the open model)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args(argv)
    if not args.bench:
        parser.print_help()
        return 0
    model = load_body_model(args.model)
    print(f"model {model.name} ({model.num_vertices} vertices, {len(model.landmarks)} landmarks), "
          f"torch {torch.__version__}, {args.threads} threads, float32, CPU")
    print(f"{'batch':>5} {'smplx fwd':>10} {'fast fwd':>9} {'ratio':>6} "
          f"{'smplx f+b':>10} {'fast f+b':>9} {'ratio':>6}   (ms)")
    for row in benchmark(model, threads=args.threads, repeats=args.repeats):
        print(f"{row['batch']:>5} {row['smplx_forward_ms']:>10.3f} {row['fast_forward_ms']:>9.3f} "
              f"{row['smplx_forward_ms'] / row['fast_forward_ms']:>5.1f}x "
              f"{row['smplx_forward_backward_ms']:>10.3f} {row['fast_forward_backward_ms']:>9.3f} "
              f"{row['smplx_forward_backward_ms'] / row['fast_forward_backward_ms']:>5.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
