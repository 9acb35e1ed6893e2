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


def test_a_cartesian_scan_gives_its_spherical_coordinates_and_refuses_nan():
    from dataclasses import replace

    from caal.errors import CaalError
    from caal.model import RadarScan

    scan = RadarScan.from_cartesian("f", None, [[3.0, 4.0, 0.0], [0.0, 0.0, 2.0], [1.0, -1.0, -np.sqrt(2.0)]])
    np.testing.assert_allclose(scan.spherical, [[5, np.arctan2(4, 3), 0], [2, 0, np.pi / 2], [2, -np.pi / 4, -np.pi / 4]], atol=1e-12)
    assert scan.spherical is scan.spherical  # derived once
    moved = replace(scan, velocity_mps=np.ones(3))  # a copy with another column keeps the coordinates
    np.testing.assert_array_equal(moved.spherical, scan.spherical)
    with pytest.raises(CaalError, match="NaN or inf in point 1"):
        RadarScan.from_cartesian("f", None, [[3.0, 4.0, 0.0], [np.nan, 0.0, 2.0]], source="scan.bin")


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


# --- randomised over many transforms and points (pytransform3d style) ---------------------------------

RNG = np.random.default_rng(2024)


def random_transforms(count=200):
    for _ in range(count):
        axis = RNG.normal(size=3)
        angle = RNG.uniform(0, np.pi)
        yield g.make_transform(axis / np.linalg.norm(axis) * angle, RNG.uniform(-5, 5, 3))


def test_random_transforms_invert_and_compose():
    for T_b_a in random_transforms():
        np.testing.assert_allclose(g.invert_transform(T_b_a) @ T_b_a, np.eye(4), atol=1e-12)
        R = T_b_a[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        points = RNG.uniform(-10, 10, (20, 3))
        np.testing.assert_allclose(g.transform_points(g.invert_transform(T_b_a), g.transform_points(T_b_a, points)), points, atol=1e-10)
        np.testing.assert_allclose(g.rvec_to_matrix(g.matrix_to_rvec(R)), R, atol=1e-12)
        q = g.quaternion_xyzw(R)
        assert q[3] >= 0 and np.linalg.norm(q) == pytest.approx(1.0)
        x, y, z, w = q  # the quaternion rotates like R
        qv = np.array([x, y, z])
        v = RNG.normal(size=3)
        rotated = v + 2 * w * np.cross(qv, v) + 2 * np.cross(qv, np.cross(qv, v))
        np.testing.assert_allclose(rotated, R @ v, atol=1e-12)
        assert g.rotation_angle_deg(R, R) == pytest.approx(0.0, abs=1e-9)


def test_random_spherical_round_trip_and_wrap():
    points = RNG.uniform(-100, 100, (5000, 3))
    sph = g.cartesian_to_spherical(points)
    assert np.all(np.abs(sph[:, 1]) <= np.pi) and np.all(np.abs(sph[:, 2]) <= np.pi / 2)
    np.testing.assert_allclose(g.spherical_to_cartesian(*sph.T), points, atol=1e-9)
    angles = RNG.uniform(-50, 50, 1000)
    wrapped = g.wrap_angle(angles)
    assert np.all((wrapped >= -np.pi) & (wrapped < np.pi))
    np.testing.assert_allclose(np.cos(wrapped), np.cos(angles), atol=1e-9)
    np.testing.assert_allclose(np.sin(wrapped), np.sin(angles), atol=1e-9)


@pytest.mark.parametrize("model, dist", [("plumb_bob", [-0.3, 0.1, 1e-3, -5e-4, -0.02]), ("rational_polynomial", [0.4, -0.1, 1e-3, 2e-4, 0.01, 0.7, -0.05, 0.02]),
                                         ("equidistant", [0.05, -0.01, 0.002, -0.0005])])
def test_camera_models_project_and_undistort_are_inverse(model, dist):
    from caal.model import CameraModel

    camera = CameraModel(np.array([[900.0, 0, 955], [0, 905.0, 545], [0, 0, 1]]), np.array(dist), 1920, 1080, "c", model)
    points = np.column_stack([RNG.uniform(-0.7, 0.7, (500, 2)), np.ones(500)]) * RNG.uniform(1, 50, (500, 1))
    pixels = camera.project(points)
    np.testing.assert_allclose(camera.undistort(pixels), points[:, :2] / points[:, 2:], atol=1e-6)
    if model != "equidistant":  # the generic projection agrees with the camera model's
        np.testing.assert_allclose(g.project_points(points, camera.camera_matrix, camera.dist_coeffs), pixels, atol=1e-9)


def test_camera_points_project_as_opencv_bit_for_bit():
    """``project_camera_points`` equals ``cv2.projectPoints`` exactly (not just closely: labels round pixels) for
    plumb_bob with 4 and 5 coefficients, none, and rational_polynomial, over 100,000 points in front of the camera
    and off to the side, with a skewed camera matrix (OpenCV ignores the skew, and so must it)."""
    import cv2

    from caal.geometry import project_camera_points

    rng = np.random.default_rng(11)
    points = np.column_stack([rng.uniform(-30, 30, 100_000), rng.uniform(-5, 5, 100_000), rng.uniform(0.5, 90, 100_000)])
    camera_matrix = np.array([[1260.5, 0.7, 960.3], [0.0, 1258.1, 540.7], [0.0, 0.0, 1.0]])
    for dist in (np.zeros(5), np.array([-0.31, 0.12, 0.0012, -0.0021]), np.array([-0.31, 0.12, 0.0012, -0.0021, 0.013]),
                 np.array([-0.3, 0.1, 0.001, -0.002, 0.01, 0.02, -0.01, 0.003])):
        expected, _ = cv2.projectPoints(points.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), camera_matrix, dist)
        assert np.array_equal(project_camera_points(points, camera_matrix, dist), expected.reshape(-1, 2))
