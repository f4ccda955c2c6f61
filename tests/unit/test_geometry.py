"""Geometry: transforms, projection, pixel conventions, polar grids."""

import math

import cv2
import numpy as np
import pytest
import torch

from bevpr.geometry.camera import (
    crop_intrinsics,
    pixels_to_grid,
    project_points,
    resize_intrinsics,
    rotate_cw_camera_transform,
    rotate_intrinsics_cw,
)
from bevpr.geometry.polar import (
    cartesian_cell_centres,
    cartesian_to_polar,
    points_to_polar_cells,
    polar_resampling_matrix,
    polar_sampling_grid,
)
from bevpr.geometry.transforms import (
    euler_to_matrix,
    is_orthonormal,
    make_se3,
    matrix_to_euler,
    matrix_to_quat,
    quat_to_matrix,
    se3_inverse,
    slerp,
    wrap_angle,
    yaw_of_quat,
)

K = np.array([[100.0, 0, 63.5], [0, 100.0, 31.5], [0, 0, 1]])


def random_rotations(n, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return quat_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))


def test_quaternion_round_trip_and_orthonormal():
    R = random_rotations(50)
    assert all(is_orthonormal(r) for r in R)
    np.testing.assert_allclose(quat_to_matrix(matrix_to_quat(R)), R, atol=1e-10)
    assert not is_orthonormal(R[0] * 1.01)
    assert not is_orthonormal(np.diag([1.0, 1.0, -1.0]))  # reflection


def test_euler_round_trip_and_yaw():
    for roll, pitch, yaw in [(0.1, -0.2, 2.5), (-1.0, 0.4, -3.0), (0.0, 0.0, 0.7)]:
        R = euler_to_matrix(roll, pitch, yaw)
        np.testing.assert_allclose(matrix_to_euler(R), (roll, pitch, yaw), atol=1e-12)
    assert yaw_of_quat(matrix_to_quat(euler_to_matrix(0, 0, 1.2))) == pytest.approx(1.2)


def test_se3_inverse_and_slerp():
    T = make_se3(random_rotations(1)[0], [1.0, -2.0, 3.0])
    np.testing.assert_allclose(se3_inverse(T) @ T, np.eye(4), atol=1e-12)
    q0 = matrix_to_quat(euler_to_matrix(0, 0, 0.0))[None]
    q1 = matrix_to_quat(euler_to_matrix(0, 0, 1.0))[None]
    q = slerp(q0, q1, np.array([0.25]))
    assert yaw_of_quat(q)[0] == pytest.approx(0.25)
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)


def test_wrap_angle_is_one_function_for_numpy_and_torch():
    a = np.array([-7.0, -math.pi, -3.0, 0.0, 3.0, math.pi, 7.0, 100.0])
    w = wrap_angle(a)
    assert ((w > -math.pi) & (w <= math.pi)).all()
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)  # same angle
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    t = wrap_angle(torch.tensor(a, dtype=torch.float32))
    assert isinstance(t, torch.Tensor) and t.dtype == torch.float32
    np.testing.assert_allclose(t.numpy(), w, atol=1e-5)


def _rig(T_body_cam):
    return torch.tensor(K, dtype=torch.float64)[None, None], torch.tensor(T_body_cam, dtype=torch.float64)[None, None]


def test_projection_known_point_and_validity():
    # Camera looking along body +x (OpenCV z = body x, x = -body y, y = -body z), 1.5 m up.
    R = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    Kt, T = _rig(make_se3(R, [0.0, 0.0, 1.5]))
    pts = torch.tensor([[10.0, 1.0, 2.0], [-10.0, 0.0, 1.5], [10.0, -20.0, 1.5]], dtype=torch.float64)
    uv, depth, valid = project_points(pts, Kt, T, (64, 128))
    # point 0: camera coords (x, y, z) = (-1, -0.5, 10)
    assert uv[0, 0, 0].tolist() == pytest.approx([63.5 - 10.0, 31.5 - 5.0])
    assert depth[0, 0].tolist() == pytest.approx([10.0, -10.0, 10.0])
    assert valid[0, 0].tolist() == [True, False, False]  # behind the camera; outside the image


def test_resize_crop_pixel_convention():
    # 2x2 area-averaging: output pixel i covers input pixels 2i, 2i+1, centred at 2i + 0.5 in the input.
    img = np.random.default_rng(0).random((8, 16)).astype(np.float32)
    small = cv2.resize(img, (8, 4), interpolation=cv2.INTER_AREA)
    K2 = resize_intrinsics(K, 0.5)
    u = np.array([2 * 3 + 0.5])
    assert 0.5 * (u + 0.5) - 0.5 == pytest.approx(3.0)
    assert K2[0, 2] == pytest.approx(0.5 * (K[0, 2] + 0.5) - 0.5)
    assert small[1, 3] == pytest.approx(img[2:4, 6:8].mean(), abs=1e-6)
    Kc = crop_intrinsics(K, 10, 5)
    assert (Kc[0, 2], Kc[1, 2]) == (K[0, 2] - 10, K[1, 2] - 5)


def test_rotate_cw_matches_cv2_and_projection():
    H, W = 6, 10
    img = np.zeros((H, W), np.uint8)
    u, v = 7, 2
    img[v, u] = 255
    rot = cv2.rotate(img, cv2.ROTATE_90_CLOCKWISE)
    vr, ur = np.argwhere(rot == 255)[0]
    Kr = rotate_intrinsics_cw(K, H)
    # a camera point projecting to (u, v) in the old image must project to (ur, vr) in the new one
    p_old = np.linalg.inv(K) @ np.array([u, v, 1.0]) * 4.0
    p_new = np.linalg.inv(rotate_cw_camera_transform()) @ np.append(p_old, 1.0)
    pix = Kr @ p_new[:3]
    assert (pix[:2] / pix[2]).tolist() == pytest.approx([ur, vr])


def test_pixels_to_grid_samples_pixel_centres():
    feat = torch.arange(12.0).reshape(1, 1, 3, 4)
    uv = torch.tensor([[[2.0, 1.0]]])
    val = torch.nn.functional.grid_sample(feat, pixels_to_grid(uv, (3, 4))[None], align_corners=False)
    assert val.item() == pytest.approx(6.0)


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-12), (torch.float32, 3e-5)])
@pytest.mark.parametrize("shape", [(32, 32, 40, 120), (16, 24, 7, 13), (5, 5, 3, 8)])
def test_cartesian_to_polar_matches_grid_sample_values_and_gradients(dtype, tol, shape):
    """The CPU path applies the bilinear weights as a sparse matrix; it must be grid_sample's resampling
    (align_corners=False, zero padding), forward and backward, on square and non-square grids, written contiguous. fp32 differs
    by rounding only: grid_sample derives its weights from fp32 coordinates, the matrix from fp64 ones."""
    H, W, R, S = shape
    g = torch.Generator().manual_seed(3)
    bev = torch.randn(3, 4, H, W, dtype=dtype, generator=g, requires_grad=True)
    grid = polar_sampling_grid(R, S).to(dtype).expand(3, -1, -1, -1)
    reference = torch.nn.functional.grid_sample(bev, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    polar = cartesian_to_polar(bev, R, S)
    torch.testing.assert_close(polar, reference, atol=tol, rtol=0)
    assert polar.is_contiguous()  # the FFTs and convolutions after it read it in this layout
    upstream = torch.randn(polar.shape, dtype=dtype, generator=g)
    (grad_ref,) = torch.autograd.grad(reference, bev, upstream)
    (grad,) = torch.autograd.grad(polar, bev, upstream)
    torch.testing.assert_close(grad, grad_ref, atol=tol * 4, rtol=0)


def test_polar_resampling_matrix_weights_sum_to_one_inside_the_lattice_and_pad_with_zeros_outside():
    """A polar cell centre between Cartesian cell centres gets 4 bilinear weights that sum to 1 and reproduce
    a linear ramp; one in the outer half cell of the square (the outer rings, near the axes) has taps off
    the grid, which are dropped (grid_sample's zero padding), not clamped."""
    R, S, H, W = 9, 30, 12, 20
    m = polar_resampling_matrix(R, S, H, W).to_dense()
    assert m.shape == (R * S, H * W) and (m >= 0).all()
    assert ((m > 0).sum(1) <= 4).all()
    x_norm, y_norm = polar_sampling_grid(R, S).double()[0].reshape(-1, 2).unbind(-1)
    col, row = ((x_norm + 1) * W - 1) / 2, ((y_norm + 1) * H - 1) / 2
    inner = (col >= 0) & (col <= W - 1) & (row >= 0) & (row <= H - 1)
    assert inner.sum() > 0.9 * R * S and (~inner).any()
    torch.testing.assert_close(m.sum(1)[inner], torch.ones(int(inner.sum()), dtype=torch.float64))
    assert (m.sum(1)[~inner] < 1 - 1e-3).all()
    ramp = torch.arange(W, dtype=torch.float64).repeat(H)  # value = column index j
    torch.testing.assert_close((m @ ramp)[inner], col[inner])


def test_cartesian_to_polar_hot_cell_and_rotation():
    X = 32
    r = 16.0
    centres = cartesian_cell_centres(X, r)
    bev = torch.zeros(1, 1, X, X, dtype=torch.float64)
    i, j = 24, 9  # x forward = centres[24], y left = centres[9]
    bev[0, 0, i, j] = 1.0
    polar = cartesian_to_polar(bev, 16, 64)
    ring, sector, inside = points_to_polar_cells(torch.tensor([centres[i], centres[j]]), 16, 64, r)
    k = polar[0, 0].argmax()
    assert inside and (k // 64, k % 64) == (ring.item(), sector.item())
    # A rig yawed by +90 deg: the landmark at body (x, y) appears at (y, -x): rows <- columns.
    bev = torch.rand(1, 3, X, X, dtype=torch.float64)
    yawed = torch.rot90(bev, k=-1, dims=(-2, -1))  # yawed[a, b] = bev[X-1-b, a]
    # index mapping: yawed cell (x', y') holds bev at (-y', x'), so a landmark at (x, y) moves to (y, -x)
    a, b = 5, 20
    assert yawed[0, 0, a, b] == bev[0, 0, X - 1 - b, a]
    p0 = cartesian_to_polar(bev, 16, 64)
    p1 = cartesian_to_polar(yawed, 16, 64)
    # query[..., s] = reference[..., s + k] with k = S/4 for +90 deg
    torch.testing.assert_close(p1, torch.roll(p0, shifts=-16, dims=-1), atol=1e-10, rtol=0)
