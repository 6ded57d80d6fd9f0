"""Tests of vslib.camera: the pinhole projection of Eqs. (3)-(6) and its input checks."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vslib.camera import Camera, intrinsic_matrix, invert_transform
from vslib.errors import FeatureBehindCameraError, FeatureOutOfViewError, ShapeError


def random_pose(rng, translation_scale=0.1):
    pose = np.eye(4)
    pose[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    pose[:3, 3] = rng.normal(scale=translation_scale, size=3)
    return pose


@pytest.fixture
def geometry(rng):
    """A random camera, end-effector pose and a point 0.5 m in front of the camera."""
    T_ec = random_pose(rng, 0.05)
    camera = Camera(2100.0, 2050.0, 330.0, 250.0, T_ec, skew=3.0)
    Te = random_pose(rng, 0.5)
    in_camera = np.array([0.01, -0.02, 0.5, 1.0])
    point = (Te @ T_ec @ in_camera)[:3]
    return camera, Te, point, in_camera[:3]


def test_project_matches_hand_computation(geometry):
    camera, Te, point, in_camera = geometry
    K = np.array([[2100.0, 3.0, 330.0], [0.0, 2050.0, 250.0], [0.0, 0.0, 1.0]])
    homogeneous = (
        (K @ np.hstack([np.eye(3), np.zeros((3, 1))]) @ np.linalg.inv(camera.T_ec))
        @ np.linalg.inv(Te)
        @ np.append(point, 1.0)
    )
    y, depth = camera.project(Te, point)
    np.testing.assert_allclose(y, homogeneous[:2] / homogeneous[2], rtol=1e-12)
    np.testing.assert_allclose(depth, in_camera[2], rtol=1e-12)
    np.testing.assert_allclose(camera.K, K, rtol=0, atol=0)


def test_invert_transform_is_matrix_inverse(rng):
    pose = random_pose(rng)
    np.testing.assert_allclose(invert_transform(pose) @ pose, np.eye(4), atol=1e-14)


def test_pz_is_m34_and_depth_of_end_effector_origin(geometry):
    camera, Te, _, _ = geometry
    assert camera.pz == camera.M[2, 3]
    # the end-effector origin, seen from the camera, is at T_ce [0, 0, 0, 1]
    np.testing.assert_allclose(camera.pz, camera.T_ce[2, 3], rtol=1e-12)


def test_non_orthonormal_rotation_raises(rng):
    T_ec = np.eye(4)
    T_ec[:3, :3] = [[-0.3, 0.0, 0.95], [0.0, -1.0, 0.0], [0.95, 0.0, 0.3]]
    with pytest.raises(ValueError, match="T_ec"):
        Camera(2000.0, 2000.0, 300.0, 300.0, T_ec)
    reflection = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="T_ec"):
        Camera(2000.0, 2000.0, 300.0, 300.0, reflection)


def test_bad_shapes_raise_shape_error(geometry):
    camera, Te, point, _ = geometry
    with pytest.raises(ShapeError, match="T_ec"):
        Camera(2000.0, 2000.0, 300.0, 300.0, np.eye(3))
    with pytest.raises(ShapeError, match="Te"):
        camera.project(Te[:3], point)
    with pytest.raises(ShapeError, match="x"):
        camera.project(Te, np.append(point, 1.0))


@pytest.mark.parametrize(("au", "av"), [(0.0, 2000.0), (-1.0, 2000.0), (2000.0, np.nan)])
def test_non_positive_focal_length_raises(au, av):
    with pytest.raises(ValueError, match="focal"):
        Camera(au, av, 300.0, 300.0, np.eye(4))
    with pytest.raises(ValueError, match="focal"):
        intrinsic_matrix(au, av, 300.0, 300.0)


def test_point_behind_camera_raises():
    camera = Camera(2000.0, 2000.0, 320.0, 240.0, np.eye(4))
    with pytest.raises(FeatureBehindCameraError):
        camera.project(np.eye(4), [0.0, 0.0, -1.0])
    with pytest.raises(FeatureBehindCameraError):
        camera.project(np.eye(4), [0.1, 0.0, 0.0])


def test_out_of_image_only_raises_when_checked():
    camera = Camera(2000.0, 2000.0, 320.0, 240.0, np.eye(4))
    point = [0.5, 0.0, 1.0]  # u = 320 + 2000 * 0.5 = 1320 px > 640
    y, _ = camera.project(np.eye(4), point)
    np.testing.assert_allclose(y, [1320.0, 240.0], rtol=1e-12)
    with pytest.raises(FeatureOutOfViewError):
        camera.project(np.eye(4), point, check_in_image=True)
    inside = [0.1, 0.0, 1.0]  # u = 520 px: inside, but within 150 px of the border
    camera.project(np.eye(4), inside, check_in_image=True)
    with pytest.raises(FeatureOutOfViewError):
        camera.project(np.eye(4), inside, check_in_image=True, margin=150.0)


def test_in_image_with_margin():
    camera = Camera(2000.0, 2000.0, 320.0, 240.0, np.eye(4), width=640, height=480)
    assert camera.in_image([0.0, 0.0])
    assert camera.in_image([640.0, 480.0])
    assert not camera.in_image([640.5, 10.0])
    assert not camera.in_image([10.0, -0.1])
    assert camera.in_image([10.0, 10.0], margin=10.0)
    assert not camera.in_image([9.9, 10.0], margin=10.0)
    assert not camera.in_image([320.0, 475.0], margin=10.0)


def test_line_parallel_to_the_image_plane_behind_the_camera_is_refused():
    camera = Camera(800.0, 800.0, 320.0, 240.0, np.eye(4))
    with pytest.raises(FeatureBehindCameraError, match="behind"):
        camera.project_line(np.eye(4), [0.0, 0.1, -1.0], [1.0, 0.0, 0.0])
    normal = camera.project_line(np.eye(4), [0.0, 0.1, 1.0], [1.0, 0.0, 0.0])
    assert abs(normal @ [320.0, 240.0 + 80.0, 1.0]) < 1e-9
