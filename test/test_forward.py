"""KeypointForward equals smplx's full SMPL forward (joints, landmark vertices, the mesh and the
global joint rotations) on random poses and shapes, for the open model and for an SMPL-format
file with pose correctives; gradients flow and are correct."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import smplx
import torch
from smplx.lbs import batch_rigid_transform, batch_rodrigues, lbs

from mfpm_ros.model.body_model import SMPL_PARENTS, load_body_model
from mfpm_ros.model.forward import ForwardOutput, KeypointForward, axis_angle_to_matrix, kinematic_levels
from test_body_model import as_float32, synthetic_smpl_arrays, write_npz

TOLERANCE_M = 1e-5


@pytest.fixture(scope="module")
def smpl_file(tmp_path_factory):
    """An SMPL-format file: SMPL's vertex count (so smplx's landmark vertex ids apply), random
    pose correctives, float32 like the official files."""
    path = tmp_path_factory.mktemp("smpl") / "SMPL_NEUTRAL.npz"
    return write_npz(path, as_float32(synthetic_smpl_arrays(num_vertices=6890, seed=21)))


def _random_inputs(batch: int, num_betas: int, dtype, seed: int = 0):
    generator = torch.Generator().manual_seed(seed)
    betas = 1.5 * torch.randn(batch, num_betas, generator=generator, dtype=dtype)
    orient = torch.randn(batch, 3, generator=generator, dtype=dtype)
    body_pose = 0.6 * torch.randn(batch, 69, generator=generator, dtype=dtype)
    transl = torch.randn(batch, 3, generator=generator, dtype=dtype)
    return betas, orient, body_pose, transl


def _reference_landmarks(model, names, vertices):
    points = []
    for name in names:
        ids, weights = model.landmarks[name]
        w = torch.as_tensor(weights, dtype=vertices.dtype)
        points.append((vertices[:, torch.as_tensor(ids)] * w[None, :, None]).sum(1))
    return torch.stack(points, 1)


def _reference_rotations(model, orient, body_pose, betas):
    """Global joint rotations from smplx's own chain (batch_rigid_transform)."""
    batch = body_pose.shape[0]
    rot = batch_rodrigues(torch.cat([orient, body_pose], 1).view(-1, 3)).view(batch, 24, 3, 3)
    v_shaped = model.v_template + torch.einsum("bl,mkl->bmk", betas, model.shapedirs)
    joints = torch.einsum("bik,ji->bjk", v_shaped, model.J_regressor)
    _, transforms = batch_rigid_transform(rot, joints, model.parents, dtype=rot.dtype)
    return transforms[..., :3, :3]


def _max_errors(model, batch=20, seed=0):
    fast = KeypointForward(model)
    layer = model.smplx_layer(batch_size=batch)
    inputs = _random_inputs(batch, model.num_betas, model.dtype, seed)
    betas, orient, body_pose, transl = inputs
    with torch.no_grad():
        expected = layer(betas=betas, global_orient=orient, body_pose=body_pose, transl=transl)
        got = fast(*inputs)
        vertices = fast.vertices(*inputs)
        # a subset (a display mesh's vertices), pose correctives included when the model has them
        subset = np.sort(np.random.default_rng(seed).choice(model.num_vertices, 97, replace=False))
        subset_vertices = fast.vertices(*inputs, vertex_ids=subset)
        rotations = _reference_rotations(model, orient, body_pose, betas)
    assert isinstance(got, ForwardOutput)
    assert got.joints.shape == (batch, 24, 3) and got.rotations.shape == (batch, 24, 3, 3)
    assert got.landmarks.shape == (batch, len(model.landmarks), 3)
    landmarks = _reference_landmarks(model, fast.landmark_names, expected.vertices)
    return {
        "joints": float((got.joints - expected.joints[:, :24]).abs().max()),
        "landmarks": float((got.landmarks - landmarks).abs().max()),
        "vertices": float((vertices - expected.vertices).abs().max()),
        "vertex_subset": float((subset_vertices - expected.vertices[:, subset]).abs().max()),
        "rotations": float((got.rotations - rotations).abs().max()),
    }


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_open_model_equals_smplx(dtype):
    model = load_body_model(dtype=dtype)
    errors = _max_errors(model)
    print(f"open model {dtype}: max |fast - smplx| {errors}")
    assert max(errors.values()) < TOLERANCE_M, errors


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_smpl_file_with_posedirs_equals_smplx(smpl_file, dtype):
    model = load_body_model(smpl_file, dtype=dtype)
    assert model.posedirs is not None and len(model.landmarks) == 11
    errors = _max_errors(model, seed=1)
    print(f"SMPL-format file {dtype}: max |fast - smplx| {errors}")
    assert max(errors.values()) < TOLERANCE_M, errors


def test_other_tree_orders_equal_smplx_lbs(smpl_file):
    """The level-by-level chain with a tree whose depth order is not the joint order (a
    permutation and index-gathered levels), against smplx's functional lbs."""
    model = load_body_model(smpl_file, dtype=torch.float64)
    parents = list(SMPL_PARENTS)
    parents[3], parents[13], parents[22] = 1, 3, 18   # spine1 under left_hip, ...
    order, _ = kinematic_levels(parents)
    assert order != list(range(24))
    model = dataclasses.replace(model, parents=torch.tensor(parents))
    fast = KeypointForward(model)
    betas, orient, body_pose, transl = _random_inputs(6, 10, torch.float64, seed=2)
    with torch.no_grad():
        vertices, joints = lbs(betas, torch.cat([orient, body_pose], 1), model.v_template,
                               model.shapedirs, model.posedirs, model.J_regressor,
                               model.parents, model.lbs_weights)
        got = fast(betas, orient, body_pose, transl)
        mesh = fast.vertices(betas, orient, body_pose, transl)
    assert torch.allclose(got.joints, joints + transl[:, None], atol=1e-7)
    assert torch.allclose(mesh, vertices + transl[:, None], atol=1e-7)
    landmarks = _reference_landmarks(model, fast.landmark_names, vertices + transl[:, None])
    assert torch.allclose(got.landmarks, landmarks, atol=1e-7)


def test_rodrigues_matches_smplx_and_is_a_rotation():
    generator = torch.Generator().manual_seed(3)
    axis_angle = torch.cat([
        torch.randn(200, 3, generator=generator, dtype=torch.float64) * 2.0,
        torch.zeros(1, 3, dtype=torch.float64),
        torch.tensor([[1e-9, 0.0, 0.0], [0.0, np.pi, 0.0], [0.0, 0.0, -np.pi + 1e-6]],
                     dtype=torch.float64),
    ])
    ours = axis_angle_to_matrix(axis_angle)
    theirs = batch_rodrigues(axis_angle)
    assert torch.allclose(ours, theirs, atol=1e-7)  # smplx adds 1e-8 inside its norm
    eye = torch.eye(3, dtype=torch.float64)
    assert torch.allclose(ours @ ours.transpose(1, 2), eye.expand_as(ours), atol=1e-12)
    assert torch.allclose(torch.linalg.det(ours), torch.ones(len(ours), dtype=torch.float64))


def test_gradients_are_correct_and_finite_at_zero_pose(smpl_file):
    model = load_body_model(smpl_file, dtype=torch.float64)
    fast = KeypointForward(model, landmark_names=("nose", "right_heel"))
    inputs = [x.requires_grad_() for x in _random_inputs(2, 10, torch.float64, seed=4)]

    def outputs(*args):
        out = fast(*args)
        return out.joints, out.landmarks, out.rotations

    assert torch.autograd.gradcheck(outputs, inputs, eps=1e-6, atol=1e-5)
    # at the rest pose (where fits start) gradients exist and are finite
    zeros = [torch.zeros(1, n, dtype=torch.float64, requires_grad=True) for n in (10, 3, 69, 3)]
    out = fast(*zeros)
    (out.joints.square().sum() + out.landmarks.square().sum()).backward()
    for tensor in zeros:
        assert torch.isfinite(tensor.grad).all()
    assert zeros[2].grad.abs().sum() > 0 and zeros[0].grad.abs().sum() > 0
    assert torch.autograd.gradcheck(outputs, zeros, eps=1e-6, atol=1e-5)


def test_gradients_flow_in_float32_open_model():
    model = load_body_model()
    fast = KeypointForward(model)
    inputs = [x.requires_grad_() for x in _random_inputs(3, 10, torch.float32, seed=5)]
    out = fast(*inputs)
    (out.joints.sum() + out.landmarks.sum() + out.rotations.sum()).backward()
    for tensor in inputs:
        assert tensor.grad is not None and torch.isfinite(tensor.grad).all()
        assert tensor.grad.abs().sum() > 0


def test_betas_broadcast_and_landmark_subset():
    model = load_body_model()
    betas, orient, body_pose, transl = _random_inputs(4, 10, torch.float32, seed=6)
    fast = KeypointForward(model)
    shared = fast(betas[:1], orient, body_pose, transl)
    each = fast(betas[:1].expand(4, -1), orient, body_pose, transl)
    assert torch.equal(shared.joints, each.joints) and torch.equal(shared.landmarks, each.landmarks)
    subset = KeypointForward(model, landmark_names=("right_heel", "nose"))
    assert subset.landmark_names == ("right_heel", "nose")
    out = subset(betas, orient, body_pose, transl)
    names = fast.landmark_names
    full = fast(betas, orient, body_pose, transl).landmarks
    assert torch.allclose(out.landmarks[:, 0], full[:, names.index("right_heel")], atol=1e-6)
    assert torch.allclose(out.landmarks[:, 1], full[:, names.index("nose")], atol=1e-6)
    with pytest.raises(KeyError, match="chin"):
        KeypointForward(model, landmark_names=("chin",))


def test_smplx_layer_is_a_real_smplx_model():
    layer = load_body_model().smplx_layer(batch_size=2)
    assert type(layer) is smplx.SMPL and layer.batch_size == 2
