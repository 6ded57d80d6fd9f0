"""Tests of vslib.config: the shipped experiment file and every schema error."""

import copy
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from vslib.config import (
    ESTIMATE_ROTATION_TOL,
    ROBOT_DOF,
    ROBOTS,
    ROTATION_TOL,
    check_rotation,
    gain_matrix,
    load_config,
    n_point_parameters,
    validate_config,
)
from vslib.errors import ConfigError

ONE_POINT = Path(__file__).resolve().parents[1] / "data" / "experiments" / "one_point.yaml"

PAPER_T_HAT = [
    [-0.3, 0.0, 0.95, 0.0],
    [0.0, -1.0, 0.0, 0.0],
    [0.95, 0.0, 0.3, 1.0],
    [0.0, 0.0, 0.0, 1.0],
]


@pytest.fixture
def raw():
    """The shipped one_point.yaml as parsed by plain yaml.safe_load (keys `true` -> True)."""
    with open(ONE_POINT, encoding="utf-8") as stream:
        return yaml.safe_load(stream)


def _raw_config():
    with open(ONE_POINT, encoding="utf-8") as stream:
        return yaml.safe_load(stream)


def _section(config, dotted):
    """The mapping at ``dotted`` in a raw config (keys `true` as parsed by safe_load)."""
    node = config
    for key in dotted.split("."):
        node = node[True if key == "true" and True in node else key]
    return node


# --- the shipped file -------------------------------------------------------------


def test_one_point_loads_with_shapes():
    config = load_config(ONE_POINT)
    assert config["experiment"] == "one_point"
    assert config["robot"] == "paper_arm"
    gains = config["gains"]
    assert gains["K1"].shape == (3, 3)
    assert gains["B"].shape == (2, 2)
    assert gains["K3"].shape == (2, 2)
    assert gains["Gamma"].shape == (38, 38)
    np.testing.assert_array_equal(gains["K1"], 40 * np.eye(3))
    np.testing.assert_array_equal(gains["B"], 1e-5 * np.eye(2))
    np.testing.assert_array_equal(gains["K3"], 0.001 * np.eye(2))
    np.testing.assert_array_equal(gains["Gamma"], 5000 * np.eye(38))
    assert config["gains_raw"] == {"K1": 40.0, "B": 1e-5, "K3": 0.001, "Gamma": 5000.0}

    camera = config["camera"]
    assert camera["true"]["intrinsics"] == {
        "au": 2182.0,
        "av": 2186.0,
        "u0": 340.0,
        "v0": 199.0,
        "skew": 0.0,
    }
    assert (camera["true"]["width"], camera["true"]["height"]) == (640, 480)
    assert camera["true"]["T_ec"]["rotation"].shape == (3, 3)
    assert camera["true"]["T_ec"]["translation"].shape == (3,)
    np.testing.assert_array_equal(camera["initial_estimate"]["T_ce"], PAPER_T_HAT)

    points = config["features"]["points"]
    assert points["true"].shape == (1, 3)
    np.testing.assert_array_equal(points["initial_estimate"], [[1.0, -0.1, 0.2]])
    for key in ("initial", "desired", "initial_velocity"):
        assert config["joints"][key].shape == (3,)
        assert config["joints"][key].dtype == np.float64

    assert config["sampling_period"] == 0.015
    assert config["frames"]["k"] == 19
    assert config["sampled"] == {"gain_scale": 5.0e-4, "substeps": 4, "duration": 8.0}


def test_paper_t_hat_defect_is_reported():
    defect = load_config(ONE_POINT)["camera"]["initial_estimate"]["rotation_defect"]
    assert defect == pytest.approx(1 - (0.3**2 + 0.95**2))
    assert defect == pytest.approx(0.0075)
    assert ROTATION_TOL < defect < ESTIMATE_ROTATION_TOL


def test_true_keys_read_as_strings():
    # PyYAML reads the key `true:` as the boolean True; load_config must not.
    config = load_config(ONE_POINT)
    assert "true" in config["camera"]
    assert "true" in config["features"]["points"]


def test_defaults_are_filled(raw):
    for key in ("description", "sampled", "image_margin"):
        del raw[key]
    del raw["joints"]["initial_velocity"]
    del _section(raw, "camera.true.intrinsics")["u0"]  # put back below: it is required
    _section(raw, "camera.true.intrinsics")["u0"] = 340.0
    raw["frames"] = {"k": 7, "policy": "motion"}
    config = validate_config(raw)
    assert config["description"] == ""
    assert config["sampled"] == {"gain_scale": 1.0, "substeps": 4, "duration": config["duration"]}
    assert config["image_margin"] == 0.0
    np.testing.assert_array_equal(config["joints"]["initial_velocity"], np.zeros(3))
    assert config["camera"]["true"]["intrinsics"]["skew"] == 0.0
    assert config["frames"] == {
        "k": 7,
        "policy": "motion",
        "spacing": 0.05,
        "threshold": 0.01,
        "when_full": "keep",
    }


def test_validated_config_validates_again(raw):
    config = validate_config(raw)
    config["gains"]["K1"] = np.diag([40.0, 30.0, 20.0])
    again = validate_config(copy.deepcopy(config))
    np.testing.assert_array_equal(again["gains"]["K1"], np.diag([40.0, 30.0, 20.0]))
    assert again["camera"]["initial_estimate"]["rotation_defect"] == pytest.approx(0.0075)


def test_result_does_not_alias_input(raw):
    config = validate_config(raw)
    config["joints"]["initial"][0] = 99.0
    assert raw["joints"]["initial"][0] == 0.05


def test_robot_tables_agree():
    assert set(ROBOT_DOF) >= ROBOTS


def test_n_point_parameters():
    assert n_point_parameters(1) == 38
    assert n_point_parameters(3) == 92
    with pytest.raises(ConfigError):
        n_point_parameters(0)


def test_gamma_size_follows_number_of_points(raw):
    points = _section(raw, "features.points")
    points[True] = [[0.7, 0.0, 0.1], [0.7, 0.05, 0.1], [0.7, 0.0, 0.15]]
    points["initial_estimate"] = [[1.0, -0.1, 0.2], [1.0, -0.15, 0.25], [1.0, -0.15, 0.15]]
    assert validate_config(raw)["gains"]["Gamma"].shape == (92, 92)


# --- gain_matrix and check_rotation directly ----------------------------------------


def test_gain_matrix_forms():
    np.testing.assert_array_equal(gain_matrix(2, 3, "g"), 2 * np.eye(3))
    np.testing.assert_array_equal(gain_matrix([1, 2], 2, "g"), np.diag([1.0, 2.0]))
    spd = [[2.0, 1.0], [1.0, 2.0]]
    np.testing.assert_array_equal(gain_matrix(spd, 2, "g"), spd)


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (0, "K1: must be positive, got 0"),
        (float("nan"), "K1: must be finite"),
        ([1.0, float("inf"), 1.0], "K1: must be finite"),
        ([[1.0, 0.0], [0.0, 1.0]], re.escape("wrong shape (got (2, 2), expected scalar, (3,)")),
        ([1.0, 2.0], re.escape("wrong shape (got (2,)")),
        (True, "K1: must be a number"),
        ("1e-5", "YAML 1.1"),
    ],
)
def test_gain_matrix_errors(value, message):
    with pytest.raises(ConfigError, match=message):
        gain_matrix(value, 3, "K1")


def test_check_rotation_errors():
    assert check_rotation(np.eye(3), "R", ROTATION_TOL) == 0.0
    with pytest.raises(ConfigError, match=r"R: not a rotation: det R = -1 <= 0"):
        check_rotation(np.diag([1.0, 1.0, -1.0]), "R", ROTATION_TOL)
    with pytest.raises(ConfigError, match=re.escape("R: wrong shape (got (2, 2)")):
        check_rotation(np.eye(2), "R", ROTATION_TOL)


# --- one test per schema error ----------------------------------------------------


def _expect_error(raw, message):
    with pytest.raises(ConfigError, match=message):
        validate_config(raw, source="one_point.yaml")


def test_unknown_top_level_key(raw):
    raw["gain"] = {"K1": 40}
    _expect_error(raw, r"^one_point\.yaml: gain: unknown key 'gain' \(allowed: experiment, ")


def test_unknown_nested_key(raw):
    _section(raw, "camera.true.intrinsics")["focal"] = 0.008
    _expect_error(
        raw,
        r"^one_point\.yaml: camera\.true\.intrinsics\.focal: unknown key 'focal'"
        r" \(allowed: au, av, u0, v0, skew\)",
    )


def test_unknown_key_in_file(tmp_path):
    text = ONE_POINT.read_text(encoding="utf-8").replace("  when_full: keep", "  when_ful: keep")
    path = tmp_path / "typo.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError, match=r"typo\.yaml: frames\.when_ful: unknown key 'when_ful'"):
        load_config(path)


def test_duplicate_key_in_file(tmp_path):
    lines = ONE_POINT.read_text(encoding="utf-8").splitlines()
    index = next(i for i, line in enumerate(lines) if line.startswith("duration:"))
    lines.insert(index + 1, "duration: 1.0")
    path = tmp_path / "twice.yaml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    with pytest.raises(
        ConfigError,
        match=rf"(?s)twice\.yaml: not valid YAML: .*duplicate key 'duration'.*line {index + 2}",
    ):
        load_config(path)


def test_missing_required_top_level_key(raw):
    del raw["sampling_period"]
    _expect_error(raw, r"^one_point\.yaml: sampling_period: missing required key$")


def test_missing_required_nested_key(raw):
    del _section(raw, "camera.initial_estimate")["T_ce"]
    _expect_error(raw, r"camera\.initial_estimate\.T_ce: missing required key")


def test_spacing_required_for_time_policy(raw):
    del raw["frames"]["spacing"]
    _expect_error(raw, r"frames\.spacing: missing required key \(required when policy is 'time'\)")


def test_wrong_point_shape(raw):
    _section(raw, "features.points")[True] = [[0.726, -0.018]]
    _expect_error(raw, re.escape("features.points.true: wrong shape (got (1, 2), expected (S, 3))"))


def test_point_estimate_shape_must_match(raw):
    _section(raw, "features.points")["initial_estimate"] = [[1.0, -0.1, 0.2], [1.0, 0.0, 0.2]]
    _expect_error(
        raw,
        re.escape("features.points.initial_estimate: wrong shape (got (2, 3), expected (1, 3)"),
    )


def test_non_number_in_array(raw):
    _section(raw, "features.points")[True] = [[0.726, "a", 0.162]]
    _expect_error(raw, re.escape("features.points.true[0][1]: must be a number, got str 'a'"))


def test_joints_length_mismatch(raw):
    raw["joints"]["desired"] = [0.0, 0.5]
    _expect_error(
        raw,
        re.escape("joints.desired: wrong shape (got (2,), expected (3,): paper_arm has 3 joints)"),
    )


def test_non_positive_scalar_gain(raw):
    raw["gains"]["K1"] = -1
    _expect_error(raw, r"^one_point\.yaml: gains\.K1: must be positive, got -1$")


def test_non_positive_vector_gain_entry(raw):
    raw["gains"]["K1"] = [40, 0, 40]
    _expect_error(raw, re.escape("gains.K1: must be positive, got 0 at index 1"))


def test_non_spd_matrix_gain(raw):
    raw["gains"]["B"] = [[1.0, 2.0], [2.0, 1.0]]  # symmetric, eigenvalues 3 and -1
    _expect_error(raw, r"gains\.B: must be symmetric positive definite, smallest eigenvalue -1")


def test_non_symmetric_matrix_gain(raw):
    raw["gains"]["K3"] = [[1.0, 0.1], [0.0, 1.0]]
    _expect_error(raw, r"gains\.K3: must be symmetric positive definite")


def test_wrong_gain_shape(raw):
    raw["gains"]["Gamma"] = [5000.0] * 39
    _expect_error(
        raw, re.escape("gains.Gamma: wrong shape (got (39,), expected scalar, (38,) or (38, 38))")
    )


def test_non_orthonormal_true_rotation(raw):
    _section(raw, "camera.true.T_ec")["rotation"] = [[0, 0, 1], [0, -1, 0], [1, 0, 0.001]]
    _expect_error(raw, r"camera\.true\.T_ec\.rotation: not a rotation: max\|R\^T R - I\|")


def test_reflection_as_true_rotation(raw):
    _section(raw, "camera.true.T_ec")["rotation"] = [[0, 0, 1], [0, 1, 0], [1, 0, 0]]
    _expect_error(raw, r"camera\.true\.T_ec\.rotation: not a rotation: det R")


def test_estimate_rotation_beyond_tolerance(raw):
    transform = copy.deepcopy(PAPER_T_HAT)
    transform[1][1] = -0.9  # column 2 has squared norm 0.81: defect 0.19 > 0.05
    _section(raw, "camera.initial_estimate")["T_ce"] = transform
    _expect_error(
        raw,
        re.escape(
            "camera.initial_estimate.T_ce[:3, :3]: not a rotation: max|R^T R - I| = 0.19"
            " > tolerance 0.05"
        ),
    )


def test_estimate_last_row_wrong(raw):
    transform = copy.deepcopy(PAPER_T_HAT)
    transform[3] = [0.0, 0.0, 1.0, 1.0]
    _section(raw, "camera.initial_estimate")["T_ce"] = transform
    _expect_error(raw, re.escape("camera.initial_estimate.T_ce: last row must be [0, 0, 0, 1]"))


def test_bad_policy_name(raw):
    raw["frames"]["policy"] = "random"
    _expect_error(raw, r"frames\.policy: must be one of 'time', 'motion', got 'random'")


def test_bad_when_full(raw):
    raw["frames"]["when_full"] = "drop"
    _expect_error(raw, r"frames\.when_full: must be one of 'keep', 'replace_oldest'")


@pytest.mark.parametrize("period", [0, -0.015])
def test_non_positive_sampling_period(raw, period):
    raw["sampling_period"] = period
    _expect_error(raw, rf"^one_point\.yaml: sampling_period: must be positive, got {period}$")


def test_unknown_robot(raw):
    raw["robot"] = "kuka_lwr"
    _expect_error(raw, r"robot: must be one of 'paper_arm', 'puma560', got 'kuka_lwr'")


def test_non_positive_intrinsics_and_sizes(raw):
    _section(raw, "camera.true.intrinsics")["au"] = 0.0
    _expect_error(raw, r"camera\.true\.intrinsics\.au: must be positive")
    raw = _raw_config()
    _section(raw, "camera.true")["width"] = 640.5
    _expect_error(raw, r"camera\.true\.width: must be an integer, got float 640\.5")


def test_negative_image_margin(raw):
    raw["image_margin"] = -1.0
    _expect_error(raw, r"image_margin: must be >= 0, got -1\.0")


def test_string_number_gets_yaml_hint(raw):
    raw["sampling_period"] = "15e-3"
    _expect_error(raw, r"sampling_period: must be a number, got str '15e-3' \(YAML 1\.1")


def test_section_must_be_mapping(raw):
    raw["sampled"] = None
    _expect_error(raw, r"sampled: must be a mapping, got NoneType")
