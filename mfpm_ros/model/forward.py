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
  tensors are kept joint-major, ``(joints * B, 3, 4)``, so a level and its parents are
  contiguous row blocks and each level is a single ``bmm`` (what costs here is the number of
  autograd nodes, not arithmetic: about 60 for forward + backward);
* only the landmark vertices are skinned, and their skinning is folded into one contraction.
  A landmark is a fixed blend ``L`` of vertices, each skinned by weights ``W`` over the joints'
  world transforms ``[G_j | p_j]``:
  ``l = sum_v L_v sum_j W_vj (G_j (x_v - J_j) + p_j) = sum_j [G_j | p_j] h_j`` with
  ``h_j = [sum_v L_v W_vj x_v - c_j J_j ; c_j]`` and ``c_j = sum_v L_v W_vj``. The rest
  vertices ``x_v`` and joints ``J_j`` are linear in beta and in the pose-corrective feature,
  so ``h`` is one precomputed affine map of them (one ``addmm``), and all landmarks are one
  batched matmul with the 24 world transforms.

The result equals smplx's full forward (same joints, same landmark vertices) to float rounding;
``test/test_forward.py`` checks 1e-5 m. ``python -m mfpm_ros.model.forward --bench`` prints timings.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np
import torch
from torch import Tensor

from .body_model import NUM_JOINTS, BodyModel

__all__ = ["ForwardOutput", "KeypointForward", "axis_angle_to_matrix", "left_jacobian",
           "kinematic_levels", "benchmark"]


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
    """Rodrigues: (N,3) axis-angle -> (N,3,3) rotation matrices (any leading shape works too).

    ``R = I + sin(t)/t K + (1-cos t)/t^2 K^2`` with ``K = skew(r)`` of the *unnormalised*
    vector, so no division by the angle appears. Both coefficients are written with
    ``torch.sinc`` (``(1-cos t)/t^2 = sinc(t/2)^2 / 2``), finite with finite gradients at
    ``t = 0``, where fitting often starts.
    """
    if skew_basis is None:
        skew_basis = torch.as_tensor(_SKEW_BASIS, dtype=axis_angle.dtype, device=axis_angle.device)
    lead = axis_angle.shape[:-1]
    flat = axis_angle.reshape(-1, 3)
    angle = torch.linalg.vector_norm(flat, dim=-1).view(-1, 1, 1)          # (N,1,1)
    sin_term = torch.sinc(angle / math.pi)                                 # sin(t)/t
    half = torch.sinc(angle / (2.0 * math.pi))                             # sin(t/2)/(t/2)
    skew = (flat @ skew_basis).view(-1, 3, 3)                              # (N,3,3)
    eye = torch.eye(3, dtype=flat.dtype, device=flat.device)
    rotation = torch.addcmul(eye, sin_term, skew)
    return torch.addcmul(rotation, half.square(), torch.bmm(skew, skew), value=0.5).view(
        *lead, 3, 3)


def left_jacobian(axis_angle: Tensor, skew_basis: Tensor | None = None) -> Tensor:
    """The left Jacobian of SO(3): (N,3) axis-angle -> (N,3,3) ``J_l`` with ``d exp(theta) =
    skew(J_l d theta) exp(theta)``: ``J_l = I + (1 - cos t)/t^2 K + (t - sin t)/t^3 K^2``,
    K = skew(theta). Both coefficients are finite at t = 0 (a series below 1e-3 rad)."""
    if skew_basis is None:
        skew_basis = torch.as_tensor(_SKEW_BASIS, dtype=axis_angle.dtype, device=axis_angle.device)
    angle = torch.linalg.vector_norm(axis_angle, dim=-1).view(-1, 1, 1)
    skew = (axis_angle @ skew_basis).view(-1, 3, 3)
    first = 0.5 * torch.sinc(angle / (2.0 * math.pi)).square()             # (1 - cos t)/t^2
    safe = angle.clamp(min=1e-3)
    second = torch.where(angle < 1e-3, 1.0 / 6.0 - angle.square() / 120.0,
                         (safe - torch.sin(safe)) / safe ** 3)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device)
    return torch.addcmul(torch.addcmul(eye, first, skew), second, torch.bmm(skew, skew))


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
    in the model's order). Runs on the model's dtype and device.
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
        self._num_landmarks = len(names)
        self._has_posedirs = model.posedirs is not None
        self._model = model  # for vertices(): the mesh arrays stay in the model, not buffers
        self._mesh_cache: dict = {}

        def buffer(name: str, value) -> None:
            self.register_buffer(name, torch.as_tensor(value, dtype=dtype, device=device),
                                 persistent=False)

        parents = [int(p) for p in model.parents.tolist()]
        order, levels = kinematic_levels(parents)
        self._identity_order = order == list(range(len(order)))
        self._level_sizes = [1] + [end - start for start, end, _ in levels]
        # per level: None (the whole previous level, in order), a (first, last+1) joint range
        # of the previous level (a view), or a list of its joint slots (an index_select)
        self._parent_selection: list = []
        for (_, _, slots), previous in zip(levels, self._level_sizes):
            if slots == list(range(previous)):
                self._parent_selection.append(None)
            elif slots == list(range(slots[0], slots[0] + len(slots))):
                self._parent_selection.append((slots[0], slots[0] + len(slots)))
            else:
                self._parent_selection.append(slots)
        self._row_index_cache: dict[tuple, Tensor] = {}  # (level, B, device) -> rows
        order_t = torch.as_tensor(order, dtype=torch.long, device=device)
        self.register_buffer("_order", order_t, persistent=False)
        self.register_buffer("_inverse_order", torch.argsort(order_t), persistent=False)
        # for the Jacobian (joint order): each joint's parent, the root's pointing at an extra
        # identity slot 24; below[k, j] = 1 when joint k is j or below it in the tree
        self.register_buffer("_parent_slot", torch.as_tensor(
            [NUM_JOINTS] + parents[1:], dtype=torch.long, device=device), persistent=False)
        below = torch.zeros(NUM_JOINTS, NUM_JOINTS, dtype=torch.float64)
        for joint in range(NUM_JOINTS):
            k = joint
            while k >= 0:
                below[joint, k] = 1.0
                k = parents[k]
        buffer("_below", below)

        # --- shape -> rest joints and bone offsets, both linear in beta (float64 precompute),
        # chain order, laid out (2, 24, 3) = [rest joints; offsets]: offset = J - J_parent, the
        # root's "offset" is its position
        j_regressor = model.J_regressor.detach().double().cpu()
        shapedirs = model.shapedirs.detach().double().cpu()                 # (V,3,NB)
        joints_template = (j_regressor @ model.v_template.detach().double().cpu())[order]
        joints_dirs = torch.einsum("jv,vcb->bjc", j_regressor, shapedirs)[:, order]  # (NB,24,3)
        to_parent = torch.zeros(NUM_JOINTS, NUM_JOINTS, dtype=torch.float64)
        for i, joint in enumerate(order):
            if parents[joint] >= 0:
                to_parent[i, order.index(parents[joint])] = 1.0
        offsets = torch.eye(NUM_JOINTS, dtype=torch.float64) - to_parent    # (24,24)
        shape_template = torch.stack([joints_template, offsets @ joints_template])  # (2,24,3)
        shape_dirs = torch.stack([joints_dirs, offsets @ joints_dirs], dim=1)       # (NB,2,24,3)
        # stored transposed, (2*24*3, 1) and (2*24*3, NB): addmm then yields (2,24,3,B),
        # joint-major like the chain
        buffer("_shape_template", shape_template.reshape(-1, 1))
        buffer("_shape_dirs", shape_dirs.reshape(self.num_betas, -1).T.contiguous())
        # d (bone offset) / d beta per joint, joint order (the root's is its position): (24,3,NB)
        buffer("_bone_dirs", shape_dirs[:, 1].permute(1, 2, 0)[torch.argsort(torch.as_tensor(order))])
        buffer("_skew_basis", _SKEW_BASIS)
        buffer("_bottom_row", torch.tensor([0.0, 0.0, 0.0, 1.0]).view(1, 1, 4))

        # --- landmarks: h = H0 + [beta; pose feature] @ H, (L, 24 joints, 4) (module docstring)
        if names:
            template, linear = self._landmark_map(model, names, order, joints_template,
                                                  joints_dirs)
            buffer("_landmark_template", template)   # (L*24*4,)
            buffer("_landmark_dirs", linear)         # (NB[+207], L*24*4)
            # for the Jacobian: the landmarks' coupling c (L,24) to each joint's position in
            # joint order, the same summed over each joint and the joints below it, and the
            # beta and pose-feature parts of h laid out for one matmul each
            joint_of_chain = torch.argsort(torch.as_tensor(order))
            coupling = template.view(len(names), NUM_JOINTS, 4)[:, joint_of_chain, 3]
            buffer("_landmark_coupling", coupling)
            buffer("_landmark_coupling_below", coupling @ below)
            nb = self.num_betas
            buffer("_landmark_shape_dirs", linear[:nb].reshape(nb * len(names), NUM_JOINTS * 4))
            if self._has_posedirs:
                buffer("_landmark_pose_dirs", linear[nb:].reshape(NUM_JOINTS - 1, 9, -1))

    @staticmethod
    def _landmark_map(model: BodyModel, names: Sequence[str], order: list[int],
                      joints_template: Tensor, joints_dirs: Tensor) -> tuple[Tensor, Tensor]:
        """(L*24*4,) constant and (NB[+207], L*24*4) linear part of h (module docstring), in
        chain order, float64. joints_template (24,3) and joints_dirs (NB,24,3) in chain order."""
        ids = sorted({int(v) for n in names for v in model.landmarks[n][0]})
        slot = {v: i for i, v in enumerate(ids)}
        blend = torch.zeros(len(names), len(ids), dtype=torch.float64)    # L: (L,M)
        for row, name in enumerate(names):
            for v, w in zip(*model.landmarks[name]):
                blend[row, slot[int(v)]] += float(w)
        ids_t = torch.as_tensor(ids, dtype=torch.long)
        weights = model.lbs_weights.detach().double().cpu()[ids_t][:, order]   # W: (M,24)
        rest = model.v_template.detach().double().cpu()[ids_t]                 # (M,3)
        # linear parts of the rest vertices: (K, M, 3) for K = NB betas [+ 207 pose features]
        dirs = model.shapedirs.detach().double().cpu()[ids_t].permute(2, 0, 1)
        if model.posedirs is not None:
            columns = (ids_t[:, None] * 3 + torch.arange(3)).reshape(-1)
            pose_dirs = model.posedirs.detach().double().cpu()[:, columns]
            dirs = torch.cat([dirs, pose_dirs.view(-1, len(ids), 3)])
        coupling = blend @ weights                                              # c: (L,24)
        vertex_part = torch.einsum("lv,vj,vc->ljc", blend, weights, rest)
        vertex_dirs = torch.einsum("lv,vj,kvc->kljc", blend, weights, dirs)
        joint_dirs = torch.zeros_like(vertex_dirs)
        joint_dirs[: joints_dirs.shape[0]] = coupling[None, :, :, None] * joints_dirs[:, None]
        template = torch.cat([vertex_part - coupling[..., None] * joints_template[None],
                              coupling[..., None]], dim=-1)                    # (L,24,4)
        linear = torch.cat([vertex_dirs - joint_dirs,
                            torch.zeros(*vertex_dirs.shape[:3], 1, dtype=torch.float64)], dim=-1)
        return template.reshape(-1), linear.reshape(linear.shape[0], -1)

    def _rows(self, level: int, slots: list[int], batch: int) -> Tensor:
        """Row indices (n*B,) of the parent slots in a joint-major (n_prev*B, ...) block."""
        device = self._order.device
        key = (level, batch, device)
        rows = self._row_index_cache.get(key)
        if rows is None:
            slots_t = torch.as_tensor(slots, device=device)
            rows = (slots_t[:, None] * batch + torch.arange(batch, device=slots_t.device)).reshape(-1)
            self._row_index_cache[key] = rows
        return rows

    # --- the forward ------------------------------------------------------------------------

    def _pose(self, betas: Tensor, global_orient: Tensor, body_pose: Tensor):
        """Shared by forward(), vertices() and jacobian(). Returns the world transforms (24, B,
        3, 4) in chain order, the rest joints (24, B, 3) in chain order, the (B, NB[+207])
        coefficients [beta; pose feature] of the linear vertex terms, and the local rotations
        (24*B, 3, 3) and axis-angles (24*B, 3) in chain order."""
        batch = body_pose.shape[0]
        if (body_pose.shape[1:] != (3 * (NUM_JOINTS - 1),) or global_orient.shape != (batch, 3)
                or betas.ndim != 2 or betas.shape[1] != self.num_betas
                or betas.shape[0] not in (1, batch)):
            raise ValueError(
                f"expected betas (B|1,{self.num_betas}), global_orient (B,3), body_pose (B,69); "
                f"got {tuple(betas.shape)}, {tuple(global_orient.shape)}, {tuple(body_pose.shape)}")
        if betas.shape[0] != batch:
            betas = betas.expand(batch, -1)
        pose = torch.cat([global_orient, body_pose], dim=1).view(batch, NUM_JOINTS, 3)
        # joint-major (24*B, 3): rows of one joint are contiguous
        chain_pose = pose.transpose(0, 1) if self._identity_order else \
            pose[:, self._order].transpose(0, 1)
        rotations = axis_angle_to_matrix(chain_pose.reshape(-1, 3), self._skew_basis)  # (24B,3,3)
        shape = torch.addmm(self._shape_template, self._shape_dirs, betas.T)   # (2*24*3, B)
        rest_joints, bone_offsets = shape.view(2, NUM_JOINTS, 3, batch).unbind(0)  # (24,3,B)
        local = torch.cat([rotations, bone_offsets.permute(0, 2, 1).reshape(-1, 3, 1)], dim=-1)
        local = torch.cat([local, self._bottom_row.expand(local.shape[0], 1, 4)], dim=1)
        # root: world = local (its offset is its rest position); each level: parent @ local
        level_local = local.split([n * batch for n in self._level_sizes], dim=0)
        level_world = [level_local[0][:, :3]]                                  # (B,3,4)
        for level, selection in enumerate(self._parent_selection):
            parent = level_world[-1]
            if isinstance(selection, tuple):
                parent = parent[selection[0] * batch:selection[1] * batch]
            elif selection is not None:
                parent = parent.index_select(0, self._rows(level, selection, batch))
            level_world.append(torch.bmm(parent, level_local[level + 1]))   # (n*B,3,4)
        world = torch.cat(level_world, dim=0).view(NUM_JOINTS, batch, 3, 4)
        coefficients = betas
        if self._has_posedirs:
            local_rot = rotations.view(NUM_JOINTS, batch, 3, 3)
            if not self._identity_order:
                local_rot = local_rot[self._inverse_order]
            eye = torch.eye(3, dtype=pose.dtype, device=pose.device)
            # smplx's pose feature: (R_j - I) of joints 1..23 in joint order, flattened
            pose_feature = (local_rot[1:] - eye).transpose(0, 1).reshape(batch, -1)
            coefficients = torch.cat([betas, pose_feature], dim=1)
        return world, rest_joints.permute(0, 2, 1), coefficients, rotations, chain_pose.reshape(-1, 3)

    def forward(self, betas: Tensor, global_orient: Tensor, body_pose: Tensor,
                transl: Tensor) -> ForwardOutput:
        """betas (B,NB) or (1,NB), global_orient (B,3), body_pose (B,69), transl (B,3)."""
        world, _, coefficients, _, _ = self._pose(betas, global_orient, body_pose)  # (24,B,3,4)
        return self._outputs(world, coefficients, transl)[0]

    def _outputs(self, world: Tensor, coefficients: Tensor, transl: Tensor
                 ) -> tuple[ForwardOutput, Tensor | None]:
        """The forward's outputs from _pose's world transforms and coefficients, and the
        landmarks' h (B, L, 24*4) (None without landmarks)."""
        batch = world.shape[1]
        by_joint = world if self._identity_order else world[self._inverse_order]
        by_joint = by_joint.transpose(0, 1)                                    # (B,24,3,4)
        rotations = by_joint[..., :3]
        joints = by_joint[..., 3] + transl.unsqueeze(1)
        if self._num_landmarks:
            h = torch.addmm(self._landmark_template, coefficients, self._landmark_dirs)
            h = h.view(batch, self._num_landmarks, NUM_JOINTS * 4)             # (B,L,96)
            # sum over chain joints j and the 4 columns k of world[j,b,:,k] h[b,l,j,k]
            world_flat = world.permute(1, 0, 3, 2).reshape(batch, NUM_JOINTS * 4, 3)
            landmarks = torch.baddbmm(transl.unsqueeze(1), h, world_flat)     # (B,L,3)
        else:
            h, landmarks = None, joints.new_zeros(batch, 0, 3)
        return ForwardOutput(joints, landmarks, rotations), h

    def jacobian(self, betas: Tensor, global_orient: Tensor, body_pose: Tensor, transl: Tensor
                 ) -> tuple[ForwardOutput, Tensor, Tensor]:
        """The forward and its exact Jacobian with respect to the parameter vector
        ``[betas (NB) | global_orient (3) | body_pose (69) | transl (3)]`` (P = NB + 75
        columns): joints (B, 24, 3, P) and landmarks (B, L, 3, P).

        Closed form, no autograd. A joint's axis-angle theta_j turns everything below it about
        the joint: with W the parent's world rotation and J_l the left Jacobian of SO(3), the
        world axis of component c is ``w_jc = W J_l(theta_j) e_c`` and a point x below j moves by
        ``w_jc x (x - p_j)``. A landmark ``l = sum_m (W_m a_m + c_m p_m)`` (module docstring)
        moves by ``w_jc x (Q_j - C_j p_j)``, Q_j and C_j its parts summed over j and the joints
        below it, plus, with pose correctives, ``sum_m [W_m | p_m] dh_m`` through the pose
        feature ``R_j - I``. Shape moves the bone offsets (each turned by its parent's world
        rotation) and the landmark blend; transl moves everything by itself.
        """
        batch = body_pose.shape[0]
        if betas.shape[0] != batch:
            betas = betas.expand(batch, -1)
        world, _, coefficients, local, _ = self._pose(betas, global_orient, body_pose)
        out, h = self._outputs(world, coefficients, transl)
        eye = torch.eye(3, dtype=world.dtype, device=world.device)
        nb, joints = self.num_betas, NUM_JOINTS
        rotation = out.rotations                                            # (B,24,3,3)
        position = out.joints - transl.unsqueeze(1)                         # (B,24,3)
        parent = torch.cat([rotation, eye.expand(batch, 1, 3, 3)], 1).index_select(1, self._parent_slot)
        pose = torch.cat([global_orient, body_pose], dim=1).view(-1, 3)
        left = left_jacobian(pose, self._skew_basis).view(batch, joints, 3, 3)
        axes = (parent @ left).transpose(-1, -2)                            # (B,24j,3c,3): w_jc
        # joints
        offset = position.unsqueeze(2) - position.unsqueeze(1)              # (B,24k,24j,3)
        turn = torch.linalg.cross(axes.unsqueeze(1), offset.unsqueeze(3), dim=-1) \
            * self._below.view(1, joints, joints, 1, 1)                     # (B,k,j,c,3)
        d_rotation = turn.permute(0, 1, 4, 2, 3).reshape(batch, joints, 3, 3 * joints)
        bone = (parent @ self._bone_dirs).reshape(batch, joints, 3 * nb)    # (B,24,3*NB)
        d_position_shape = self._below @ bone                               # (B,24,3*NB)
        d_transl = eye.expand(batch, joints, 3, 3)
        joints_jac = torch.cat([d_position_shape.view(batch, joints, 3, nb), d_rotation, d_transl], -1)
        lm = self._num_landmarks
        if not lm:
            return out, joints_jac, joints_jac.new_zeros(batch, 0, 3, joints_jac.shape[-1])
        # landmarks: the part of each joint, in joint order
        world_b = world.transpose(0, 1)                                     # (B,24,3,4) chain
        part = (world_b.unsqueeze(1) @ h.view(batch, lm, joints, 4, 1)).squeeze(-1)
        part = part.index_select(2, self._inverse_order)                    # (B,L,24,3)
        lever = self._below.T @ part - self._landmark_coupling_below.unsqueeze(-1) * position.unsqueeze(1)
        turn = torch.linalg.cross(axes.unsqueeze(1), lever.unsqueeze(3), dim=-1)  # (B,L,j,c,3)
        d_rotation = turn.permute(0, 1, 4, 2, 3).reshape(batch, lm, 3, 3 * joints)
        world_flat = world_b.transpose(-1, -2).reshape(batch, joints * 4, 3)
        if self._has_posedirs:
            # through the pose feature R_m - I of joints 1..23: dR = skew(J_l e_c) R
            local_joint = local.view(joints, batch, 3, 3).index_select(0, self._inverse_order)[1:]
            d_local = (left[:, 1:].transpose(-1, -2) @ self._skew_basis).view(
                batch, joints - 1, 3, 3, 3) @ local_joint.transpose(0, 1).unsqueeze(2)
            d_h = d_local.reshape(batch, joints - 1, 3, 9).transpose(0, 1).reshape(
                joints - 1, batch * 3, 9) @ self._landmark_pose_dirs         # (23,3B,L*96)
            d_h = d_h.view(joints - 1, batch, 3 * lm, joints * 4).transpose(0, 1).reshape(
                batch, -1, joints * 4)
            d_corrective = (d_h @ world_flat).view(batch, 3 * (joints - 1), lm, 3).permute(0, 2, 3, 1)
            d_rotation = torch.cat([d_rotation[..., :3], d_rotation[..., 3:] + d_corrective], -1)
        d_shape = (self._landmark_shape_dirs @ world_flat).view(batch, nb, lm, 3).permute(0, 2, 3, 1) \
            + (self._landmark_coupling @ d_position_shape).view(batch, lm, 3, nb)
        d_transl = eye.expand(batch, lm, 3, 3)
        return out, joints_jac, torch.cat([d_shape, d_rotation, d_transl], dim=-1)

    def vertices(self, betas: Tensor, global_orient: Tensor, body_pose: Tensor,
                 transl: Tensor, vertex_ids: np.ndarray | None = None) -> Tensor:
        """The posed mesh (B,V,3) by linear blend skinning, same conventions as forward();
        with vertex_ids (M,) only those vertices (B,M,3), each exactly as in the full mesh
        (a display mesh skins a third of the vertices)."""
        rest_flat, dirs, weights = self._mesh_arrays(vertex_ids)
        batch = body_pose.shape[0]
        world, rest_joints, coefficients, _, _ = self._pose(betas, global_orient, body_pose)
        rest_points = torch.addmm(rest_flat, coefficients, dirs).view(batch, -1, 3)   # (B,V,3)
        rotation, position = world[..., :3], world[..., 3:]         # (24,B,3,3), (24,B,3,1)
        # joint j moves a rest point x to R_j (x - J_j) + p_j = R_j x + (p_j - R_j J_j)
        shift = position - rotation @ rest_joints.unsqueeze(-1)
        transforms = torch.cat([rotation, shift], dim=-1).permute(1, 0, 2, 3).reshape(batch, -1, 12)
        blended = (weights @ transforms).view(batch, -1, 3, 4)                  # (B,V,3,4)
        posed = (blended[..., :3] @ rest_points.unsqueeze(-1)).squeeze(-1) + blended[..., 3]
        return posed + transl.unsqueeze(1)

    def _mesh_arrays(self, vertex_ids: np.ndarray | None) -> tuple[Tensor, Tensor, Tensor]:
        """(rest (V*3,), blend directions (K, V*3), skinning weights (V, 24) in the transforms'
        joint order) of all vertices or of vertex_ids, made once per vertex set, device, dtype."""
        like = self._shape_dirs  # follows .to(device/dtype) of this module
        key = (None if vertex_ids is None else np.asarray(vertex_ids).tobytes(), like.device,
               like.dtype)
        cached = self._mesh_cache.get(key)
        if cached is None:
            model = self._model
            rest = model.v_template
            dirs = model.shapedirs.permute(2, 0, 1)                                # (NB, V, 3)
            if model.posedirs is not None:
                dirs = torch.cat([dirs, model.posedirs.view(model.posedirs.shape[0], -1, 3)])
            weights = model.lbs_weights[:, self._order.tolist()]
            if vertex_ids is not None:
                index = torch.as_tensor(np.asarray(vertex_ids, dtype=np.int64), device=rest.device)
                rest, dirs, weights = rest[index], dirs[:, index], weights[index]
            cached = tuple(t.to(like).contiguous() for t in (
                rest.reshape(-1), dirs.reshape(dirs.shape[0], -1), weights))
            if len(self._mesh_cache) >= 4:      # a node switching resolutions back and forth
                self._mesh_cache.clear()
            self._mesh_cache[key] = cached
        return cached


# --- benchmark ---------------------------------------------------------------------------

def _interleaved_ms(functions: dict, repeats: int, rounds: int = 7) -> dict[str, tuple[float, float]]:
    """name -> (median, best) over ``rounds`` of the mean time of one call, in ms. The
    functions take turns round by round, so load from other processes on a shared machine
    hits all of them alike; the best round is the closest to the undisturbed cost."""
    import statistics
    import time
    per_round = max(1, repeats // rounds)
    for fn in functions.values():
        for _ in range(max(3, per_round // 4)):
            fn()
    means: dict[str, list[float]] = {name: [] for name in functions}
    for _ in range(rounds):
        for name, fn in functions.items():
            start = time.perf_counter()
            for _ in range(per_round):
                fn()
            means[name].append((time.perf_counter() - start) / per_round * 1e3)
    return {name: (statistics.median(v), min(v)) for name, v in means.items()}


def benchmark(model: BodyModel, batch_sizes=(1, 10), threads: int = 2, repeats: int = 210
              ) -> list[dict]:
    """Time smplx's full SMPL forward against KeypointForward, forward alone and forward +
    backward of a loss on the joints (smplx: joints plus one vertex, so the mesh is in the
    graph as it is when fitting keypoint vertices; fast: joints plus landmarks)."""
    torch.set_num_threads(threads)
    fast = KeypointForward(model)
    rows = []
    for batch in batch_sizes:
        layer = model.smplx_layer(batch_size=batch)
        generator = torch.Generator().manual_seed(0)
        betas, orient, pose, transl = [
            (0.3 * torch.randn(batch, n, generator=generator, dtype=model.dtype)).requires_grad_()
            for n in (model.num_betas, 3, 69, 3)]

        def smplx_forward():
            with torch.no_grad():
                layer(betas=betas, global_orient=orient, body_pose=pose, transl=transl)

        def smplx_forward_backward():
            out = layer(betas=betas, global_orient=orient, body_pose=pose, transl=transl)
            (out.joints[:, :24].square().sum() + out.vertices[:, :1].sum()).backward()

        def fast_forward():
            with torch.no_grad():
                fast(betas, orient, pose, transl)

        def fast_forward_backward():
            out = fast(betas, orient, pose, transl)
            (out.joints.square().sum() + out.landmarks.sum()).backward()

        timings = _interleaved_ms({f.__name__: f for f in (
            smplx_forward, smplx_forward_backward, fast_forward, fast_forward_backward)}, repeats)
        row = {"batch": batch, "threads": threads, "vertices": model.num_vertices}
        for name, (median, best) in timings.items():
            row[f"{name}_ms"], row[f"{name}_best_ms"] = median, best
        rows.append(row)
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    from .body_model import load_body_model

    parser = argparse.ArgumentParser(prog="python -m mfpm_ros.model.forward",
                                     description="Fast keypoint forward of a body model.")
    parser.add_argument("--bench", action="store_true", help="time smplx vs the fast forward")
    parser.add_argument("--model", default=None, help="model file (default: the open model)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=210)
    parser.add_argument("--float64", action="store_true", help="time in float64 (default float32)")
    args = parser.parse_args(argv)
    if not args.bench:
        parser.print_help()
        return 0
    model = load_body_model(args.model, dtype=torch.float64 if args.float64 else torch.float32)
    print(f"model {model.name}: {model.num_vertices} vertices, {len(model.landmarks)} landmarks, "
          f"pose correctives: {model.posedirs is not None}; torch {torch.__version__}, "
          f"{args.threads} threads, {model.dtype}, CPU")
    print("ms per call, median (best) of 7 interleaved rounds")
    print(f"{'batch':>5} | {'smplx fwd':>16} {'fast fwd':>16} {'ratio':>6} | "
          f"{'smplx fwd+bwd':>16} {'fast fwd+bwd':>16} {'ratio':>6}")

    def cell(row, name):
        return f"{row[name + '_ms']:.3f} ({row[name + '_best_ms']:.3f})"

    for row in benchmark(model, threads=args.threads, repeats=args.repeats):
        print(f"{row['batch']:>5} | {cell(row, 'smplx_forward'):>16} "
              f"{cell(row, 'fast_forward'):>16} "
              f"{row['smplx_forward_ms'] / row['fast_forward_ms']:5.1f}x | "
              f"{cell(row, 'smplx_forward_backward'):>16} "
              f"{cell(row, 'fast_forward_backward'):>16} "
              f"{row['smplx_forward_backward_ms'] / row['fast_forward_backward_ms']:5.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
