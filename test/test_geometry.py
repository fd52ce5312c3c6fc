"""mfpm_ros.geometry: the one camera (projection, the rule for points behind it, CameraInfo)
and the numpy rotations."""
from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from mfpm_ros.geometry import MIN_DEPTH_M, Camera, CameraInfoError
from mfpm_ros.geometry.rotations import (about_axis, axis_angle_to_matrix, euler_to_matrix,
                                         matrix_to_axis_angle)
from msg_adapters.inputs import AdapterError
from msg_adapters.outputs import rotations_to_quaternions

CAM = Camera(fx=800.0, fy=820.0, cx=330.0, cy=250.0, width=640, height=480)


def test_projection_is_the_pinhole_model_for_numpy_and_torch():
    points = np.array([[0.0, 0.0, 2.0], [1.0, -0.5, 4.0], [-0.3, 0.2, 1.5]])
    expected = np.stack([800.0 * points[:, 0] / points[:, 2] + 330.0,
                         820.0 * points[:, 1] / points[:, 2] + 250.0], 1)
    np.testing.assert_allclose(CAM.project(points), expected)
    uv = CAM.project(torch.as_tensor(points))
    assert isinstance(uv, torch.Tensor) and uv.dtype == torch.float64
    np.testing.assert_allclose(uv.numpy(), expected)
    np.testing.assert_allclose(CAM.K @ points[1] / points[1, 2], [*expected[1], 1.0])
    assert CAM.in_front(points).all()
    assert CAM.inside(expected).tolist() == [True, True, True]
    assert CAM.inside(np.array([[-0.1, 10.0], [640.0, 10.0], [10.0, 479.9]])).tolist() == \
        [False, False, True]


def test_points_at_or_behind_the_camera_are_finite_and_not_in_front():
    points = np.array([[0.2, 0.1, 0.0], [0.2, 0.1, -3.0], [0.2, 0.1, MIN_DEPTH_M],
                       [0.2, 0.1, 2 * MIN_DEPTH_M]])
    assert CAM.in_front(points).tolist() == [False, False, False, True]
    uv = CAM.project(points)
    assert np.isfinite(uv).all()
    # projected from the clamped depth: the same pixel for every depth at or below the floor
    np.testing.assert_allclose(uv[0], uv[1])
    np.testing.assert_allclose(uv[0], [800.0 * 0.2 / MIN_DEPTH_M + 330.0,
                                       820.0 * 0.1 / MIN_DEPTH_M + 250.0])
    # the optimiser's gradients stay finite through the camera plane
    x = torch.as_tensor(points, dtype=torch.float64).requires_grad_()
    CAM.project(x).square().sum().backward()
    assert torch.isfinite(x.grad).all()


def test_camera_is_frozen_and_from_image_centres_the_principal_point():
    with pytest.raises(dataclasses.FrozenInstanceError):
        CAM.fx = 1.0
    cam = Camera.from_image(300, 400)
    assert (cam.cx, cam.cy, cam.fx, cam.fy) == (150.0, 200.0, 500.0, 500.0)   # the diagonal
    assert Camera.from_image(1280, 720, 900.0).focal == 900.0
    assert cam.is_valid() and not dataclasses.replace(cam, fx=float("nan")).is_valid()
    assert not dataclasses.replace(cam, height=0).is_valid()


def _camera_info(**fields):
    base = dict(k=[900.0, 0.0, 640.0, 0.0, 910.0, 360.0, 0.0, 0.0, 1.0], width=1280, height=720)
    base.update(fields)
    return SimpleNamespace(**base)


def test_from_camera_info_reads_k_and_the_image_size():
    cam = Camera.from_camera_info(_camera_info())
    assert cam == Camera(fx=900.0, fy=910.0, cx=640.0, cy=360.0, width=1280, height=720)


@pytest.mark.parametrize("fields,field", [
    ({"k": [900.0, 0.0, 640.0]}, "CameraInfo.k"),
    ({"k": [0.0] * 9}, "CameraInfo.k"),
    ({"k": [math.nan, 0, 640, 0, 900, 360, 0, 0, 1]}, "CameraInfo.k"),
    ({"width": 0}, "CameraInfo.width/height"),
    ({"k": None}, "CameraInfo"),
    ({"height": "tall"}, "CameraInfo"),
])
def test_a_bad_camera_info_raises_an_error_naming_the_field(fields, field):
    with pytest.raises(CameraInfoError) as error:
        Camera.from_camera_info(_camera_info(**fields))
    assert isinstance(error.value, ValueError)
    # the text has the "field: problem" form the message adapters' error reads
    assert AdapterError(str(error.value)).field == field


def test_rotations_round_trip_and_keep_the_angle_in_zero_to_pi():
    rng = np.random.default_rng(0)
    aa = rng.normal(size=(300, 3))
    angles = np.concatenate([rng.uniform(0, np.pi - 1e-6, 298), [1e-10, np.pi - 1e-9]])
    aa *= (angles / np.linalg.norm(aa, axis=1))[:, None]
    matrices = axis_angle_to_matrix(aa)
    np.testing.assert_allclose(matrices @ matrices.transpose(0, 2, 1), np.broadcast_to(np.eye(3), (300, 3, 3)),
                               atol=1e-12)
    np.testing.assert_allclose(matrix_to_axis_angle(matrices), aa, atol=1e-7)
    assert axis_angle_to_matrix(aa.reshape(3, 100, 3)).shape == (3, 100, 3, 3)
    # a 180-degree turn (the orientation flip) comes back as angle pi
    flip = matrix_to_axis_angle(about_axis("y", math.pi))
    assert np.linalg.norm(flip) == pytest.approx(math.pi)
    np.testing.assert_allclose(about_axis("z", math.pi / 2) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0],
                               atol=1e-15)
    np.testing.assert_allclose(euler_to_matrix(np.array([0.0, 90.0, 0.0])), about_axis("y", math.pi / 2),
                               atol=1e-15)


def test_quaternions_are_in_ros_field_order_x_y_z_w():
    # 90 degrees about z: (0, 0, sin 45, cos 45); 180 about x: (1, 0, 0, 0)
    q = rotations_to_quaternions(np.stack([about_axis("z", math.pi / 2), about_axis("x", math.pi),
                                           np.eye(3)]))
    s = math.sqrt(0.5)
    np.testing.assert_allclose(q, [[0, 0, s, s], [1, 0, 0, 0], [0, 0, 0, 1]], atol=1e-15)
    rng = np.random.default_rng(1)
    q = rotations_to_quaternions(axis_angle_to_matrix(rng.normal(size=(100, 3))))
    assert (q[:, 3] >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
