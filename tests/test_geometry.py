import numpy as np
import pytest

from caal import geometry as g


def test_spherical_conventions_hand_computed():
    # 10 m straight ahead, 10 m to the left (az +90 deg), 10 m up (el +90 deg)
    points = g.spherical_to_cartesian([10, 10, 10], np.radians([0, 90, 0]), np.radians([0, 0, 90]))
    np.testing.assert_allclose(points, [[10, 0, 0], [0, 10, 0], [0, 0, 10]], atol=1e-9)
    # az = atan2(y, x) positive to the left, el = asin(z / r) positive up
    sph = g.cartesian_to_spherical(np.array([[1.0, 1.0, np.sqrt(2.0)]]))
    np.testing.assert_allclose(sph[0], [2.0, np.pi / 4, np.pi / 4], atol=1e-12)


def test_spherical_round_trip():
    rng = np.random.default_rng(0)
    points = rng.uniform(-20, 20, size=(100, 3))
    sph = g.cartesian_to_spherical(points)
    np.testing.assert_allclose(g.spherical_to_cartesian(sph[:, 0], sph[:, 1], sph[:, 2]), points, atol=1e-9)


def test_transform_inverse_and_direction():
    T_b_a = g.make_transform(np.array([0.1, -0.2, 0.3]), [1.0, 2.0, 3.0])
    p_a = np.array([[0.5, -1.0, 2.0]])
    p_b = g.transform_points(T_b_a, p_a)
    np.testing.assert_allclose(p_b[0], T_b_a[:3, :3] @ p_a[0] + T_b_a[:3, 3])
    np.testing.assert_allclose(g.transform_points(g.invert_transform(T_b_a), p_b), p_a, atol=1e-12)


def test_projection_pinhole_hand_computed():
    K = np.array([[800.0, 0, 960], [0, 810.0, 540], [0, 0, 1]])
    pixels = g.project_points(np.array([[1.0, -0.5, 4.0]]), K, np.zeros(5))
    np.testing.assert_allclose(pixels[0], [960 + 800 * 0.25, 540 - 810 * 0.125])


def test_undistort_inverts_projection_with_distortion():
    K = np.array([[900.0, 0, 955], [0, 900.0, 545], [0, 0, 1]])
    dist = np.array([-0.12, 0.03, 3e-4, -2e-4, 0.0])
    points = np.array([[0.5, 0.3, 3.0], [-1.0, 0.2, 4.0], [0.05, -0.4, 2.0]])
    normalised = g.undistort_pixels(g.project_points(points, K, dist), K, dist)
    np.testing.assert_allclose(normalised, points[:, :2] / points[:, 2:], atol=1e-7)


def test_quaternion_and_angle():
    R = g.rvec_to_matrix([0, 0, np.pi / 2])
    q = g.quaternion_xyzw(R)
    np.testing.assert_allclose(q, [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-12)
    assert g.rotation_angle_deg(np.eye(3), R) == pytest.approx(90.0)
    np.testing.assert_allclose(g.matrix_to_rvec(R), [0, 0, np.pi / 2], atol=1e-12)
