"""Tests of vslib.plant_pybullet: the projection convention of the rendered camera, the
dynamics against PaperArm, the pybullet plant against the exact ODE plant, rendered
centroid and Hough accuracy, sensing options, lost features and the sensing config."""

import copy
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pybullet")

import vslib.processes  # noqa: E402
from vslib.camera import Camera  # noqa: E402
from vslib.config import load_config, validate_config  # noqa: E402
from vslib.errors import ConfigError  # noqa: E402
from vslib.experiments import build_point_system  # noqa: E402
from vslib.plant_pybullet import (  # noqa: E402
    PybulletResult,
    Scene,
    SensingOptions,
    Sensors,
    encoder_resolution,
    opengl_projection,
    simulate_pybullet,
    torque_limits_from_power,
)
from vslib.plant_pybullet.plant import run_sensing_variants  # noqa: E402
from vslib.simulate import STOP_STATUSES, simulate  # noqa: E402
from vslib.vision import blob_centroid, detect_line  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "data" / "experiments" / "one_point.yaml"


@pytest.fixture(scope="module")
def cfg():
    return load_config(CONFIG)


@pytest.fixture(scope="module")
def system(cfg):
    return build_point_system(cfg)


@pytest.fixture(scope="module")
def sampled_system(cfg, system):
    return system.with_gains(cfg.sampled.gain_scale)


@pytest.fixture(scope="module")
def scene(system):
    with Scene.for_system(system) as world:
        yield world


def _camera_grid(camera, depth, margin=25, nu=6, nv=5):
    """Pixel targets over the whole image and their points in the camera frame."""
    targets = np.array(
        [
            (u, v)
            for u in np.linspace(margin, camera.width - margin, nu)
            for v in np.linspace(margin, camera.height - margin, nv)
        ]
    )
    x = (targets[:, 0] - camera.u0) / camera.au * depth
    y = (targets[:, 1] - camera.v0) / camera.av * depth
    return targets, np.c_[x, y, np.full(len(x), depth)]


def _render_errors(world, camera_pose, points_camera):
    """Detected centroid minus the pinhole projection, (m, 2), sphere at each point."""
    errors = []
    for x_c in points_camera:
        x_w = camera_pose[:3, :3] @ x_c + camera_pose[:3, 3]
        world.set_marker_position(0, x_w)
        found, _ = blob_centroid(world.render(camera_pose), "r")
        errors.append(found - (camera_pose[:3, :3].T @ (x_w - camera_pose[:3, 3]))[:2])
    return np.array(errors)


# --- the projection convention ------------------------------------------------------


def test_projection_convention_over_the_whole_image(system):
    """A sphere's centroid lies within 0.3 px of the pinhole projection everywhere,
    and the row offset ``cv = 1`` of `vslib.plant_pybullet` is real: without it every
    centroid is one row off."""
    camera = system.camera
    targets, points = _camera_grid(camera, depth=0.4)
    pose = system.arm.fkine(system.q0) @ camera.T_ec
    with Scene(system.arm, camera, points=[[0.0, 0.0, -1.0]]) as world:
        found = []
        for x_c in points:
            world.set_marker_position(0, pose[:3, :3] @ x_c + pose[:3, 3])
            found.append(blob_centroid(world.render(pose), "r")[0])
    error = np.array(found) - targets
    assert np.abs(error).max() < 0.3, np.abs(error).max()
    assert np.abs(error.mean(axis=0)).max() < 0.1
    with Scene(system.arm, camera, points=[[0.0, 0.0, -1.0]], row_offset=0.0) as world:
        world.set_marker_position(0, pose[:3, :3] @ points[7] + pose[:3, 3])
        shifted = blob_centroid(world.render(pose), "r")[0] - targets[7]
    assert shifted[1] == pytest.approx(-1.0, abs=0.3)
    assert abs(shifted[0]) < 0.3


def test_projection_honours_an_off_centre_principal_point(system):
    camera = Camera(1500.0, 1600.0, 250.0, 300.0, system.camera.T_ec, width=640, height=480)
    targets, points = _camera_grid(camera, depth=0.3, nu=3, nv=3)
    pose = system.arm.fkine(system.q0) @ camera.T_ec
    with Scene(system.arm, camera, points=[[0.0, 0.0, -1.0]]) as world:
        found = []
        for x_c in points:
            world.set_marker_position(0, pose[:3, :3] @ x_c + pose[:3, 3])
            found.append(blob_centroid(world.render(pose), "r")[0])
    assert np.abs(np.array(found) - targets).max() < 0.3


def test_opengl_projection_maps_the_principal_point(system):
    camera = system.camera
    matrix = opengl_projection(camera, 0.01, 5.0, row_offset=0.0, col_offset=0.0)
    clip = matrix @ np.array([0.0, 0.0, -1.0, 1.0])  # on the optical axis (GL looks along -z)
    ndc = clip[:2] / clip[3]
    np.testing.assert_allclose(
        ndc, [2 * camera.u0 / camera.width - 1, 1 - 2 * camera.v0 / camera.height]
    )


# --- dynamics and kinematics ------------------------------------------------------


def test_mass_matrix_and_inverse_dynamics_match_paper_arm(system, scene, rng):
    arm = system.arm
    for _ in range(10):
        q, qd, qdd = (rng.uniform(-2.0, 2.0, 3) for _ in range(3))
        np.testing.assert_allclose(scene.mass_matrix(q), arm.inertia(q), rtol=1e-9, atol=1e-12)
        expected = arm.inertia(q) @ qdd + arm.coriolis(q, qd) @ qd + arm.gravity(q)
        np.testing.assert_allclose(
            scene.inverse_dynamics(q, qd, qdd), expected, rtol=1e-9, atol=1e-12
        )
        np.testing.assert_allclose(
            scene.inverse_dynamics(q, np.zeros(3), np.zeros(3)), arm.gravity(q), atol=1e-12
        )


def test_end_effector_pose_matches_fkine(system, scene, rng):
    for _ in range(5):
        q = rng.uniform(-2.0, 2.0, 3)
        scene.reset(q)
        np.testing.assert_allclose(scene.ee_pose(), system.arm.fkine(q), atol=1e-6)


def test_no_motors_no_damping(system, scene):
    """Holding G(q) keeps the arm at rest; a torque step gives the model's acceleration."""
    arm = system.arm
    q0 = np.array([0.2, 0.4, -0.3])
    scene.reset(q0)
    scene.step(arm.gravity(q0), steps=200)
    q, qd = scene.joint_state()
    assert np.abs(q - q0).max() < 1e-6 and np.abs(qd).max() < 1e-5
    scene.reset(q0, np.array([0.5, -0.3, 0.2]))
    tau = arm.gravity(q0) + np.array([0.002, -0.01, 0.004])
    qd_before = scene.joint_state()[1]
    scene.step(tau, steps=1)
    qdd = (scene.joint_state()[1] - qd_before) / scene.physics_dt
    expected = arm.forward_dynamics(q0, qd_before, tau)
    np.testing.assert_allclose(qdd, expected, rtol=2e-2, atol=0.05)


# --- the pybullet plant against the exact ODE plant ---------------------------------


def test_pybullet_plant_matches_the_exact_plant_with_ideal_sensing(sampled_system):
    """Same controller, same rescaled gains, sensing from the model: over 1.5 s the joint
    trajectories agree within 1e-4 rad (measured: about 3e-5; pybullet integrates by
    semi-implicit Euler at 1 kHz, the ODE plant by RK4 at 3.75 ms) and the image within
    0.25 px (measured about 0.1)."""
    exact = simulate(sampled_system, mode="sampled", duration=1.5)
    plant = simulate_pybullet(sampled_system, duration=1.5, sensing=SensingOptions.ideal())
    assert exact.status == plant.status == "completed"
    assert plant.mode == "pybullet"
    np.testing.assert_allclose(plant.t, exact.t)
    assert np.abs(plant.q - exact.q).max() < 1e-4
    assert np.abs(plant.qd - exact.qd).max() < 5e-4
    assert np.abs(plant.y - exact.y).max() < 0.25
    scale = np.abs(exact.theta_hat - exact.theta_hat[0]).max()
    assert np.abs(plant.theta_hat - exact.theta_hat).max() < 0.05 * scale
    assert plant.image_error[-1, 0] < 0.5 * plant.image_error[0, 0]


def test_rendered_closed_loop_measures_the_point_within_a_third_of_a_pixel(sampled_system):
    exact = simulate(sampled_system, mode="sampled", duration=0.6)
    plant = simulate_pybullet(sampled_system, duration=0.6)
    assert plant.status == "completed", plant.message
    assert plant.centroid_error.shape == (plant.t.size, 1)
    assert plant.centroid_error.max() < 0.3
    assert np.abs(plant.y - exact.y).max() < 0.5
    assert plant.render_ms.size == plant.t.size and np.all(plant.render_ms > 0)
    assert plant.realtime_factor > 0


@pytest.mark.parametrize("experiment", ["one_point", "three_points", "six_dof"])
def test_marker_windows_give_the_pixels_of_the_whole_image(experiment, rng):
    from vslib.plant_pybullet.scene import POINT_COLOURS
    from vslib.vision import colour_mask

    system = build_point_system(CONFIG.parent / f"{experiment}.yaml")
    with Scene.for_system(system) as world:
        seen = 0
        for _ in range(12):
            world.reset(system.q0 + rng.normal(0.0, 0.02, system.arm.n))
            full, windowed = world.render(), world.render_markers()
            inside = np.any(windowed != 255, axis=2)
            # the rendered windows hold the full image's pixels (but for rare single levels)
            if inside.any():
                assert np.mean(np.any(windowed != full, axis=2)[inside]) < 1e-3
            for s in range(len(world.marker_positions)):
                mask = colour_mask(full, POINT_COLOURS[s])
                seen += bool(mask.any())
                np.testing.assert_array_equal(colour_mask(windowed, POINT_COLOURS[s]), mask)
        assert seen >= 8  # the markers were in view, not only absent from both images
        np.testing.assert_array_equal(world.render_markers(), world.render_markers())


def test_a_scene_with_a_bar_renders_the_whole_image_for_points(system):
    with Scene.for_system(system, lines=[([0.3, 0.0, 0.2], [0.0, 1.0, 0.0])]) as world:
        world.reset(system.q0)
        assert world.marker_windows() is None
        np.testing.assert_array_equal(world.render_markers(), world.render())


def test_windowed_rendering_leaves_a_closed_loop_run_unchanged(cfg, monkeypatch):
    system = build_point_system(CONFIG.parent / "three_points.yaml").with_gains(
        cfg.sampled.gain_scale
    )
    sensing = SensingOptions.ideal(features="rendered")
    windowed = simulate_pybullet(system, duration=0.3, sensing=sensing.replace(render_windows=True))
    calls = []
    monkeypatch.setattr(Scene, "render_markers", lambda *a: calls.append(1))
    whole = simulate_pybullet(system, duration=0.3, sensing=sensing)
    assert not calls  # off by default
    assert windowed.status == whole.status == "completed"
    for name in ("q", "y", "y_detected", "tau", "theta_hat"):
        np.testing.assert_array_equal(getattr(windowed, name), getattr(whole, name))


def test_result_round_trip(sampled_system, tmp_path):
    plant = simulate_pybullet(sampled_system, duration=0.09, sensing=SensingOptions.ideal())
    plant.save(tmp_path)
    loaded = PybulletResult.load(tmp_path)
    for name in PybulletResult.ARRAYS:
        np.testing.assert_array_equal(getattr(loaded, name), getattr(plant, name))
    assert loaded.info["plant"] == "pybullet"


# --- lost features ---------------------------------------------------------------------


def test_a_run_shorter_than_one_period_is_refused(sampled_system):
    """It took no step and reported "completed" at t = 0."""
    from vslib.errors import SimulationInputError

    with pytest.raises(SimulationInputError, match="the pybullet plant would take no step"):
        simulate_pybullet(sampled_system, duration=0.01)


def test_a_configuration_or_its_sensing_section_is_named(sampled_system, cfg):
    """They raised AttributeErrors ('q0', 'velocity_filter_time_constant')."""
    from vslib.errors import SimulationInputError

    with pytest.raises(SimulationInputError, match="this is a configuration; build its system"):
        simulate_pybullet(cfg, duration=0.03)
    with pytest.raises(SimulationInputError, match=r"SensingOptions.from_config\(config.sensing\)"):
        simulate_pybullet(sampled_system, duration=0.03, sensing=cfg.sensing)


def test_a_closed_scene_or_one_of_another_system_or_a_bad_seed_is_refused(
    sampled_system, line_system
):
    """A line system in a points scene ran until it reported the line "lost"; a closed
    scene raised "'NoneType' object cannot be interpreted as an integer"; seed="a" failed
    in numpy."""
    from vslib.errors import SimulationInputError

    with Scene.for_system(sampled_system) as world:
        with pytest.raises(SimulationInputError, match=r"scene: built for a 3-joint arm with 1"):
            simulate_pybullet(line_system, duration=0.03, scene=world)
    with pytest.raises(SimulationInputError, match="scene: it is closed"):
        simulate_pybullet(sampled_system, duration=0.03, scene=world)
    for seed in ("a", -1, 1.5, True):
        with pytest.raises(SimulationInputError, match="seed: must be a non-negative integer"):
            simulate_pybullet(sampled_system, duration=0.03, seed=seed)
    with pytest.raises(ValueError, match=r"pixel_noise_std: must be a finite number >= 0, got -1"):
        SensingOptions.ideal().replace(pixel_noise_std=-1)
    with pytest.raises(ValueError, match=r"velocity_filter_time_constant: must be a finite"):
        SensingOptions.ideal().replace(velocity_filter_time_constant=float("nan"))


def test_a_lost_feature_stops_the_run_with_a_status(sampled_system):
    with Scene.for_system(sampled_system) as world:
        world.set_marker_position(0, [-1.0, 0.0, 0.1])  # behind the arm, out of view
        result = simulate_pybullet(sampled_system, duration=0.3, scene=world)
    assert result.status == "feature_lost" and result.status in STOP_STATUSES
    assert "no blob" in result.message
    assert result.t.size == 1
    assert np.all(np.isfinite(result.y))


def test_a_feature_leaving_the_image_is_lost_not_guessed(system):
    # the literal gains under the hold throw the point out of the image within a few frames
    result = simulate_pybullet(system, duration=0.3)
    assert result.status == "feature_lost", result.message
    assert "border" in result.message or "no blob" in result.message
    assert result.t[-1] < 0.3
    assert np.all(np.isfinite(result.q)) and np.all(np.isfinite(result.y_measured))


# --- sensing ---------------------------------------------------------------------------


def test_encoder_resolution_and_torque_limits_from_the_paper():
    ratios = [480 / 49, 12.0, 384 / 49]
    np.testing.assert_allclose(
        encoder_resolution(2000, ratios), [3.2070e-4, 2.6180e-4, 4.0088e-4], rtol=1e-4
    )
    np.testing.assert_allclose(
        torque_limits_from_power([20.0, 10.0, 10.0], ratios, 8000.0),
        [0.9354, 0.5730, 0.3742],
        rtol=1e-3,
    )


def test_sensors_quantize_difference_filter_and_delay():
    resolution = np.array([0.01, 0.02, 0.05])
    options = SensingOptions(
        features="model",
        encoder_resolution=resolution,
        velocity="difference",
        velocity_filter_time_constant=0.01,
        camera_latency_frames=1,
    )
    sensors = Sensors(options, 0.01, np.zeros(3), np.random.default_rng(0))
    q_measured, qd_measured = sensors.joints(np.array([0.015, -0.015, 0.12]), np.ones(3))
    np.testing.assert_allclose(q_measured, [0.01, -0.02, 0.1])
    np.testing.assert_array_equal(qd_measured, np.zeros(3))  # no earlier reading
    q2, qd2 = sensors.joints(np.array([0.025, -0.015, 0.12]), np.ones(3))
    alpha = np.exp(-1.0)
    np.testing.assert_allclose(qd2, (1 - alpha) * np.array([1.0, 0.0, 0.0]))
    first, q_first = sensors.image(q_measured, np.array([[1.0, 2.0]]))
    np.testing.assert_array_equal(first, [[1.0, 2.0]])
    second, q_second = sensors.image(q2, np.array([[3.0, 4.0]]))
    np.testing.assert_array_equal(second, [[1.0, 2.0]])  # one frame late
    np.testing.assert_array_equal(q_second, q_measured)  # paired with its own joints


def test_pixel_noise_has_the_configured_spread():
    sensors = Sensors(
        SensingOptions(pixel_noise_std=0.5), 0.01, np.zeros(3), np.random.default_rng(1)
    )
    samples = np.array([sensors.image(None, np.zeros((1, 2)))[0].ravel() for _ in range(4000)])
    assert samples.std() == pytest.approx(0.5, rel=0.05)


def test_torque_limits_clip_the_applied_torque(sampled_system):
    limits = np.array([1e-3, 0.25, 0.05])
    result = simulate_pybullet(
        sampled_system,
        duration=0.15,
        sensing=SensingOptions(features="model", torque_limits=limits),
    )
    assert np.all(np.abs(result.tau[:-1]) <= limits + 1e-15)
    assert np.any(np.isclose(np.abs(result.tau[:-1, 1]), 0.25))


def test_sensing_config_defaults_and_errors(cfg):
    sensing = cfg.sensing
    assert sensing.camera_latency_frames == 1
    options = SensingOptions.from_config(sensing)
    np.testing.assert_allclose(
        options.encoder_resolution, encoder_resolution(2000, [480 / 49, 12.0, 384 / 49])
    )
    assert options.velocity == "difference" and options.features == "rendered"
    raw = yaml_raw()
    del raw["sensing"]
    defaults = validate_config(raw).sensing
    assert defaults.encoder == sensing.encoder
    np.testing.assert_array_equal(defaults.gear_ratios, sensing.gear_ratios)
    raw = yaml_raw()
    raw["sensing"] = {"velocity": {"method": "guess"}}
    with pytest.raises(ConfigError, match=r"sensing\.velocity\.method"):
        validate_config(raw)
    raw["sensing"] = {"gear_ratios": [[1.0, 2.0]]}
    with pytest.raises(ConfigError, match=r"sensing\.gear_ratios"):
        validate_config(raw)
    raw["sensing"] = {"camera_latency": 1}
    with pytest.raises(ConfigError, match=r"unknown key 'camera_latency'"):
        validate_config(raw)
    ideal = SensingOptions.from_config(
        copy.deepcopy(sensing), encoder_resolution=None, camera_latency_frames=0
    )
    assert ideal.encoder_resolution is None and ideal.camera_latency_frames == 0


def yaml_raw():
    import yaml

    with open(CONFIG, encoding="utf-8") as stream:
        return yaml.safe_load(stream)


# --- Hough on a rendered bar ----------------------------------------------------------


def test_hough_line_of_a_rendered_bar_matches_its_projection(system):
    camera = system.camera
    pose = system.arm.fkine(system.q0) @ camera.T_ec
    # a bar through a point 0.4 m ahead of the camera, across the view
    centre = pose[:3, :3] @ np.array([0.01, -0.005, 0.4]) + pose[:3, 3]
    direction = pose[:3, :3] @ np.array([1.0, 0.35, 0.1])
    with Scene(system.arm, camera, lines=[(centre, direction)]) as world:
        line, used = detect_line(world.render(pose), "b")
    assert used > 200
    # the true image line through the projections of two points of the 3-D line
    ends = [centre - 0.05 * direction, centre + 0.05 * direction]
    pixels = [camera.K @ (pose[:3, :3].T @ (x - pose[:3, 3])) for x in ends]
    truth = np.cross(pixels[0] / pixels[0][2], pixels[1] / pixels[1][2])
    truth /= np.hypot(truth[0], truth[1])
    truth *= np.sign(truth @ line)
    np.testing.assert_allclose(line[:2], truth[:2], atol=2e-3)
    for u in (50.0, 320.0, 590.0):  # distance (px) between the two lines along the image
        v_true = -(truth[0] * u + truth[2]) / truth[1]
        assert abs(line[0] * u + line[1] * v_true + line[2]) < 0.3


# --- lines in pybullet (experiment C) -------------------------------------------------

LINE_CONFIG = CONFIG.parent / "line.yaml"


@pytest.fixture(scope="module")
def line_cfg():
    return load_config(LINE_CONFIG)


@pytest.fixture(scope="module")
def line_system(line_cfg):
    from vslib.experiments import build_line_system

    return build_line_system(line_cfg).with_gains(line_cfg.sampled.gain_scale)


@pytest.fixture(scope="module")
def line_scene(line_system):
    with Scene.for_system(line_system) as world:
        yield world


def _line_poses(system, line_cfg, count=8, seed=3):
    """q0, the desired joints and random joints near them (the line stays in view)."""
    rng = np.random.default_rng(seed)
    desired = np.array(line_cfg.joints.desired)
    poses = [system.q0, desired]
    poses += [system.q0 + rng.uniform(-0.03, 0.03, 3) for _ in range(count - 2)]
    return poses


def test_rendered_line_normal_matches_project_line_over_poses(line_system, line_scene, line_cfg):
    """Hough + refinement on the rendered bar against ``cam.project_line`` of the true 3-D
    line, over 8 poses. Tolerances: angle 0.03 deg, offset at the image centre 0.25 px,
    largest distance over the image 0.3 px. Measured: angle <= 0.01 deg, offset about
    0.1 px, largest distance <= 0.15 px (the bar's axis image is the bisector of its two
    silhouette edges; a parallel-edge fit was off by up to 0.9 px)."""
    from vslib.imagelines import line_errors
    from vslib.vision import LineTracker

    camera, arm = line_system.camera, line_system.arm
    worst = {"angle_deg": 0.0, "offset_px": 0.0, "max_px": 0.0}
    for q in _line_poses(line_system, line_cfg):
        line_scene.reset(q)
        line = LineTracker().measure(line_scene.render())
        truth = camera.project_line(
            arm.fkine(q), line_system.line_point, line_system.line_direction
        )
        normal = line / np.linalg.norm(line)
        normal *= np.sign(normal @ truth)
        errors = line_errors(normal[None], truth, camera.width, camera.height)
        for key in worst:
            worst[key] = max(worst[key], float(np.abs(errors[key][0])))
    print("rendered line against project_line, worst over 8 poses:", worst)
    assert worst["angle_deg"] < 0.03
    assert worst["offset_px"] < 0.25
    assert worst["max_px"] < 0.3


def test_line_sign_rule_along_a_motion_corrects_inconsistent_orientations(
    line_system, line_scene, line_cfg
):
    """Along a short motion (q0 to the goal, 12 frames) the measured normal never flips;
    fed with the raw lines multiplied by random signs, the rule (agree with b_hat at the
    start, then with the previous normal) gives the true normal's sign at every frame."""
    from vslib.plant_pybullet import LineMeasurement
    from vslib.vision import LineTracker

    camera, arm = line_system.camera, line_system.arm
    desired = np.array(line_cfg.joints.desired)
    tracker = LineTracker()
    raw, truths = [], []
    for s in np.linspace(0.0, 1.0, 12):
        q = (1.0 - s) * line_system.q0 + s * desired
        line_scene.reset(q)
        raw.append(tracker.measure(line_scene.render()))
        truths.append(
            camera.project_line(arm.fkine(q), line_system.line_point, line_system.line_direction)
        )
    raw, truths = np.array(raw), np.array(truths)
    flips = np.where(np.random.default_rng(0).random(len(raw)) < 0.5, -1.0, 1.0)
    flips[:2] = (1.0, -1.0)  # both signs occur
    fed = raw * flips[:, None]
    assert np.any(np.einsum("ij,ij->i", fed, truths) < 0)  # inconsistent without the rule
    rule = LineMeasurement(line_system, {})
    oriented = np.array([rule.orient(line) for line in fed])
    assert np.all(np.einsum("ij,ij->i", oriented, truths) > 0)
    assert np.all(np.einsum("ij,ij->i", oriented[1:], oriented[:-1]) > 0)
    np.testing.assert_allclose(oriented, truths, atol=1e-5)
    # the rule's start: the model's b_hat(q0, theta_hat0), which the truth agrees with
    b_hat0 = line_system.feature.b(line_system.q0, line_system.theta_hat0)
    assert oriented[0] @ b_hat0 > 0


def test_pybullet_line_loop_with_rendered_lines_follows_the_exact_plant(line_system):
    """Experiment C (rescaled sampled gains) over 0.8 s: pybullet with the line measured
    from the pixels against the exact ODE plant with ideal sensing. Joints within 5e-4 rad
    (measured about 1e-4), the detected line within 0.3 px of the truth over the image and
    with its sign (|n_detected - n_true| < 1e-5; a wrong sign would give ~2)."""
    exact = simulate(line_system, mode="sampled", duration=0.8)
    plant = simulate_pybullet(line_system, duration=0.8)
    assert exact.status == plant.status == "completed", plant.message
    assert plant.info["feature"] == "line"
    assert np.abs(plant.q - exact.q).max() < 5e-4
    errors = plant.line_detection_error()
    assert errors["max_px"].size == plant.t.size
    assert errors["max_px"].max() < 0.3
    assert errors["normal"].max() < 1e-5
    assert plant.centroid_error.size == 0
    assert plant.render_ms.size == plant.t.size
    ideal = simulate_pybullet(line_system, duration=0.8, sensing=SensingOptions.ideal())
    assert ideal.status == "completed"
    assert np.abs(ideal.q - exact.q).max() < 5e-4


def test_a_lost_line_stops_the_run_with_a_status(line_system):
    """The bar out of view: the run stops at once with ``feature_lost``, nothing guessed."""
    away = line_system.line_point + np.array([-1.0, -1.0, 0.0])
    with Scene(
        line_system.arm, line_system.camera, lines=[(away, line_system.line_direction)]
    ) as world:
        result = simulate_pybullet(line_system, duration=0.3, scene=world)
    assert result.status == "feature_lost" and "no line" in result.message
    assert result.t.size == 1
    assert np.all(np.isfinite(result.y)) and result.y_measured.size == 0


def test_a_line_leaving_the_image_is_lost_not_guessed(line_cfg):
    """The literal gains under the hold throw the line out of view within a few frames:
    the run stops with ``feature_lost`` (or the model's ``left_image``), never a NaN."""
    from vslib.experiments import build_line_system

    result = simulate_pybullet(build_line_system(line_cfg), duration=0.5)
    assert result.status in ("feature_lost", "left_image", "estimated_depth_nonpositive")
    assert result.t[-1] < 0.5
    assert np.all(np.isfinite(result.q)) and np.all(np.isfinite(result.y_measured))


def test_line_pixel_noise_moves_the_chord_ends_by_the_configured_spread(line_system):
    from vslib.imagelines import image_line_segment
    from vslib.plant_pybullet import LineMeasurement

    rule = LineMeasurement(line_system, {})
    normal, _ = line_system.measure(line_system.q0)
    rng = np.random.default_rng(2)
    ends = image_line_segment(normal[0], 640, 480)
    distances = []
    for _ in range(2000):
        noisy = rule.perturb(normal, rng, 0.5)[0]
        assert noisy @ normal[0] > 0
        distances.extend(np.c_[ends, np.ones(2)] @ noisy / np.hypot(noisy[0], noisy[1]))
    assert np.std(distances) == pytest.approx(0.5, rel=0.05)


def test_torque_saturation_is_counted_not_hidden():
    from dataclasses import replace

    system = build_point_system(CONFIG, gain_scale=5e-4)
    tight = replace(SensingOptions.ideal(), torque_limits=np.full(3, 0.05))
    result = simulate_pybullet(system, duration=0.06, sensing=tight)
    assert result.info["torque_saturated_samples"] > 0
    assert np.all(np.abs(result.tau[:-1]) <= 0.05 + 1e-12)


def test_sensing_variants_in_worker_processes_match_runs_in_this_process(sampled_system):
    """`run_sensing_variants` runs each option in its own process and scene: the results
    come back in the order given, each bit for bit the run of this process."""
    ideal = SensingOptions.ideal(features="rendered")
    variants = [ideal.replace(pixel_noise_std=0.5), ideal.replace(camera_latency_frames=1)]
    runs = run_sensing_variants(sampled_system, variants, duration=0.15, seed=3, processes=2)
    assert len(runs) == 2
    for options, run in zip(variants, runs, strict=True):
        here = simulate_pybullet(sampled_system, duration=0.15, sensing=options, seed=3)
        assert isinstance(run, PybulletResult) and run.status == "completed"
        assert run.info["sensing"] == here.info["sensing"]
        for name in ("q", "y", "theta_hat", "tau", "y_measured"):
            np.testing.assert_array_equal(getattr(run, name), getattr(here, name))
    assert not np.array_equal(runs[0].y_measured, runs[1].y_measured)
    with pytest.raises(ValueError, match="processes"):
        run_sensing_variants(sampled_system, variants, processes=0)


def test_sensing_variants_follow_vslib_processes_by_default(sampled_system, monkeypatch):
    """No count: ``VSLIB_PROCESSES`` (1: in this process, no pool), else the cores."""

    def no_pool(count):
        raise AssertionError(f"a pool of {count} was started")

    monkeypatch.setattr(vslib.processes, "worker_pool", no_pool)
    monkeypatch.setenv("VSLIB_PROCESSES", "1")
    ideal = SensingOptions.ideal()
    runs = run_sensing_variants(sampled_system, [ideal, ideal], duration=0.03)
    assert [run.status for run in runs] == ["completed", "completed"]
    monkeypatch.setenv("VSLIB_PROCESSES", "2")
    with pytest.raises(AssertionError, match="a pool of 2"):
        run_sensing_variants(sampled_system, [ideal, ideal], duration=0.03)
