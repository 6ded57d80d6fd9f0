"""Tests of vslib.config: the shipped files, the typed frozen sections, changed copies,
the error messages, the bounds and the YAML reader. (The mutations of every kind are in
tests/test_bad_input.py.)"""

from __future__ import annotations

import ast
import copy
import pickle
import re
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import yaml

import vslib.config
from vslib.config import (
    ESTIMATE_ROTATION_TOL,
    MAX_STEPS,
    ROTATION_TOL,
    SENSING_DEFAULTS,
    ExperimentConfig,
    check_rotation,
    check_run_length,
    load_config,
    validate_config,
)
from vslib.errors import ConfigError
from vslib.estimation import FRAME_POLICIES
from vslib.experiments import build_line_system, build_system
from vslib.lines import LINE_PARAMETERIZATIONS
from vslib.robots import ROBOT_DOF, ROBOT_MODELS

DATA = Path(__file__).resolve().parents[1] / "data" / "experiments"
ONE_POINT = DATA / "one_point.yaml"
LINE = DATA / "line.yaml"
PAPER_T_HAT = [[-0.3, 0.0, 0.95, 0.0], [0.0, -1.0, 0.0, 0.0], [0.95, 0.0, 0.3, 1.0], [0, 0, 0, 1]]


@pytest.fixture(scope="module")
def config():
    return load_config(ONE_POINT)


@pytest.fixture
def raw():
    """one_point.yaml as plain yaml.safe_load reads it (the key `true:` becomes True)."""
    return yaml.safe_load(ONE_POINT.read_text(encoding="utf-8"))


def _expect(raw, pattern):
    with pytest.raises(ConfigError, match=pattern):
        validate_config(raw, source="one_point.yaml")


# --- the shipped files --------------------------------------------------------------


@pytest.mark.parametrize("name", ["one_point", "three_points", "line", "six_dof"])
def test_every_shipped_file_loads_and_builds(name):
    config = load_config(DATA / f"{name}.yaml")
    assert isinstance(config, ExperimentConfig)
    assert config.source.endswith(f"{name}.yaml")
    system = build_system(config)
    assert system.arm.n == config.dof == ROBOT_DOF[config.robot]
    assert system.feature.n_params == system.controller.law.Gamma.shape[0]


def test_one_point_values_as_written(config):
    assert (config.experiment, config.robot, config.kind) == ("one_point", "paper_arm", "points")
    # gains stay as written: scalars here (the builders size them)
    gains = config.gains
    assert (gains.K1, gains.B, gains.K3, gains.Gamma) == (40.0, 1e-5, 0.001, 5000.0)
    assert all(isinstance(value, float) for value in (gains.K1, gains.B, gains.K3, gains.Gamma))
    true = config.camera.true
    assert (true.intrinsics.au, true.intrinsics.av, true.intrinsics.u0) == (2182.0, 2186.0, 340.0)
    assert true.intrinsics.skew == 0.0
    assert (true.width, true.height) == (640, 480) and isinstance(true.width, int)
    assert true.T_ec.rotation.shape == (3, 3) and true.T_ec.translation.shape == (3,)
    np.testing.assert_array_equal(config.camera.initial_estimate.T_ce, PAPER_T_HAT)
    points = config.features.points
    assert points.true.shape == (1, 3) and points.n_points == 1
    np.testing.assert_array_equal(points.initial_estimate, [[1.0, -0.1, 0.2]])
    for name in ("initial", "desired", "initial_velocity"):
        array = getattr(config.joints, name)
        assert array.shape == (3,) and array.dtype == np.float64
    assert config.sampling_period == 0.015 and config.frames.k == 19
    assert (config.sampled.gain_scale, config.sampled.substeps, config.sampled.duration) == (
        5.0e-4,
        4,
        8.0,
    )
    assert config.feature is points


def test_paper_t_hat_defect_is_reported(config):
    defect = config.camera.initial_estimate.rotation_defect
    assert defect == pytest.approx(1 - (0.3**2 + 0.95**2)) == pytest.approx(0.0075)
    assert ROTATION_TOL < defect < ESTIMATE_ROTATION_TOL


def test_safe_load_keys_true_are_read_as_strings(raw):
    assert True in raw["camera"]  # what PyYAML does with the key `true:`
    config = validate_config(raw)
    assert config.camera.true.width == 640 and config.features.points.true.shape == (1, 3)


def test_defaults_are_filled(raw):
    for key in ("description", "sampled", "image_margin", "sensing"):
        del raw[key]
    del raw["joints"]["initial_velocity"]
    raw["frames"] = {"k": 7, "policy": "motion"}
    config = validate_config(raw)
    assert config.description == "" and config.image_margin == 0.0
    assert (config.sampled.gain_scale, config.sampled.substeps) == (1.0, 4)
    assert config.sampled.duration == config.duration
    np.testing.assert_array_equal(config.joints.initial_velocity, np.zeros(3))
    frames = config.frames
    assert (frames.k, frames.policy, frames.spacing, frames.threshold, frames.when_full) == (
        7,
        "motion",
        0.05,
        0.01,
        "keep",
    )
    sensing = config.sensing
    assert sensing.features == SENSING_DEFAULTS["features"]
    np.testing.assert_array_equal(sensing.gear_ratios, SENSING_DEFAULTS["gear_ratios"])
    assert sensing.encoder.enabled and sensing.torque_limits.enabled
    assert sensing.camera_latency_frames == 1


def test_sensing_defaults_of_another_robot_are_disabled():
    config = load_config(DATA / "six_dof.yaml")
    raw = config.to_dict()
    del raw["sensing"]
    defaults = validate_config(raw).sensing
    assert defaults.gear_ratios is None
    assert not defaults.encoder.enabled and not defaults.torque_limits.enabled
    with pytest.raises(ConfigError, match=r"sensing\.gear_ratios: missing required key"):
        config.replace(sensing={"gear_ratios": None, "encoder": {"enabled": True}})


# --- frozen objects and changed copies -----------------------------------------------


def test_sections_and_arrays_are_frozen(config):
    """Assigning says how to change a copy (it was pydantic's "Instance is frozen")."""
    with pytest.raises(
        ConfigError, match=r"duration: ExperimentConfig is frozen: .*replace\(duration="
    ):
        config.duration = 1.0
    with pytest.raises(ConfigError, match=r"K1: GainsConfig is frozen: .*'<section>.K1'"):
        config.gains.K1 = 1.0
    with pytest.raises(ValueError, match="read-only"):
        config.joints.initial[0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        config.camera.initial_estimate.T_ce[0, 0] = 1.0


def test_replace_validates_again(config):
    changed = config.replace(**{"gains.K1": [40.0, 30.0, 20.0], "duration": 4.0})
    np.testing.assert_array_equal(changed.gains.K1, [40.0, 30.0, 20.0])
    assert changed.duration == 4.0 and config.duration == 5.0  # the original is unchanged
    assert changed.gains.B == config.gains.B and changed.source == config.source
    # a mapping merges into its section
    merged = config.replace(gains={"Gamma": 1.0e3})
    assert (merged.gains.Gamma, merged.gains.K1) == (1.0e3, 40.0)
    # model_copy(update=...) validates too
    assert config.model_copy(update={"frames.k": 5}).frames.k == 5
    with pytest.raises(ConfigError, match=r"one_point\.yaml: frames\.k: must be >= 1, got 0"):
        config.model_copy(update={"frames": {"k": 0}})
    with pytest.raises(ConfigError, match=r"gains\.K1: must be positive, got -1"):
        config.replace(**{"gains.K1": -1.0})
    with pytest.raises(ConfigError, match=r"gains\.gamma: unknown key 'gamma'"):
        config.replace(**{"gains.gamma": 1.0})
    with pytest.raises(ConfigError, match=r"duration: not a section"):
        config.replace(**{"duration.x": 1.0})
    # a cross-key rule is checked again: the joints must fit the robot
    with pytest.raises(ConfigError, match=r"joints\.desired: wrong shape .*paper_arm has 3"):
        config.replace(**{"joints.desired": [0.0, 0.5]})


def test_a_sampled_duration_left_out_follows_duration_in_changed_copies(config):
    """line.yaml leaves ``sampled.duration`` out: it is ``duration``, in a copy with
    another ``duration`` too (it stayed at the file's 5 s); one_point.yaml writes it."""
    line = load_config(LINE)
    assert line.sampled.duration == line.duration == 5.0
    assert "duration" not in line.to_dict()["sampled"]
    shorter = line.replace(duration=1.0)
    assert shorter.sampled.duration == 1.0
    assert line.model_copy(update={"duration": 2.0}).sampled.duration == 2.0
    assert shorter.replace(**{"gains.K1": 30.0}).sampled.duration == 1.0  # it still follows
    assert build_system(shorter).sampled_duration == 1.0
    assert pickle.loads(pickle.dumps(shorter)).replace(duration=3.0).sampled.duration == 3.0
    # once given, it is the file's own value and stays
    given = line.replace(**{"sampled.duration": 4.0})
    assert given.replace(duration=1.0).sampled.duration == 4.0
    assert given.to_dict()["sampled"]["duration"] == 4.0
    # a file that writes it keeps it
    assert config.sampled.duration == 8.0 and config.replace(duration=1.0).sampled.duration == 8.0
    # however the config is validated (model_validate too, not only validate_config)
    again = vslib.config.ExperimentConfig.model_validate(line.to_dict())
    assert again.replace(duration=1.0).sampled.duration == 1.0
    # shorter than one sampling period: the system is refused at build, by the key
    for changes, extra in (
        ({"sampled.duration": 0.01}, ""),
        ({"duration": 0.01}, "duration's value"),
    ):
        with pytest.raises(
            ConfigError, match=f"line.yaml: sampled.duration: 0.01 s is shorter.*{extra}"
        ):
            build_system(line.replace(**changes))


def test_a_numpy_integer_is_an_integer(config):
    """``np.int64(10)`` for ``frames.k`` was refused with "must be an integer, got int64
    10"; a numpy float or bool still is (strict)."""
    changed = config.replace(**{"frames.k": np.int64(10), "sampled.substeps": np.int32(2)})
    assert changed.frames.k == 10 and type(changed.frames.k) is int
    assert changed.sampled.substeps == 2
    for value in (np.float64(10.0), np.bool_(True), True):
        with pytest.raises(ConfigError, match="frames.k: must be an integer"):
            config.replace(**{"frames.k": value})


def test_equal_copies_pickles_and_dicts(config):
    again = load_config(ONE_POINT)
    assert again == config and again is not config
    assert config.replace(duration=4.0) != config
    assert pickle.loads(pickle.dumps(config)) == config
    assert copy.deepcopy(config) == config
    assert validate_config(config.to_dict()) == config
    assert load_config(config) is config


def test_result_does_not_alias_input(raw):
    joints = raw["joints"]["initial"]
    config = validate_config(raw)
    joints[0] = 99.0
    assert config.joints.initial[0] == 0.05


def test_facts_come_from_the_model_modules(config):
    assert set(ROBOT_MODELS) == set(ROBOT_DOF)
    assert ROBOT_MODELS["paper_arm"]().n == ROBOT_DOF["paper_arm"]
    with pytest.raises(
        ConfigError, match=r"frames\.policy: must be one of 'time', 'motion' or 'information'"
    ):
        config.replace(**{"frames.policy": "random"})
    assert FRAME_POLICIES == ("time", "motion", "information")
    assert "minimal" in LINE_PARAMETERIZATIONS


def test_config_imports_only_model_level_modules():
    tree = ast.parse(Path(vslib.config.__file__).read_text(encoding="utf-8"))
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level:
            imported.add((node.module or "").split(".")[0])
        elif isinstance(node, ast.Import):
            imported.update(alias.name for alias in node.names if alias.name.startswith("vslib"))
    assert not imported & {"simulate", "experiments", "checks", "figures", "systems"}


# --- gains: as written, sized by the builders ----------------------------------------


def test_gamma_is_checked_against_the_parameter_count(raw):
    raw["features"]["points"][True] = [[0.7, 0.0, 0.1], [0.7, 0.05, 0.1], [0.7, 0.0, 0.15]]
    raw["features"]["points"]["initial_estimate"] = [[1.0, -0.1, 0.2]] * 3
    raw["gains"]["Gamma"] = [5000.0] * 92
    assert validate_config(raw).gains.Gamma.shape == (92,)
    raw["gains"]["Gamma"] = [5000.0] * 38
    _expect(
        raw, re.escape("gains.Gamma: wrong shape (got (38,), expected scalar, (92,) or (92, 92))")
    )


def test_line_gamma_is_sized_for_the_parameterization_used():
    config = load_config(LINE)
    for parameterization, size in (("paper", 107), ("minimal", 53)):
        system = build_line_system(config, parameterization=parameterization)
        assert system.controller.law.Gamma.shape == (size, size)
        np.testing.assert_array_equal(system.controller.law.Gamma, 1.0e7 * np.eye(size))
    vector = config.replace(**{"gains.Gamma": [1.0e7] * 107})
    with pytest.raises(ConfigError, match=r"line\.yaml: gains\.Gamma: wrong shape .*'minimal'"):
        build_line_system(vector, parameterization="minimal")


def test_gain_forms(config):
    matrix = [[2.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 1.0]]
    changed = config.replace(**{"gains.K1": matrix, "gains.B": [1e-5, 2e-5]})
    system = build_system(changed)
    np.testing.assert_array_equal(system.controller.K1, matrix)
    np.testing.assert_array_equal(system.controller.B, np.diag([1e-5, 2e-5]))


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (0, "gains.K1: must be positive, got 0"),
        (float("nan"), "gains.K1: must be finite"),
        ([1.0, float("inf"), 1.0], "gains.K1: must be finite"),
        ([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "smallest eigenvalue -1"),
        ([[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], r"max\|G - G\^T\| = 0.1"),
        (True, "gains.K1: must be a number or a list of numbers, got bool True"),
        ("1e-5", r"write 1\.0e-5"),
        ([[1.0, 0.0, 0.0]], r"wrong shape \(got \(1, 3\)\)"),
    ],
)
def test_gain_errors(config, value, message):
    with pytest.raises(ConfigError, match=message):
        config.replace(**{"gains.K1": value})


# --- messages ----------------------------------------------------------------------


def test_message_format(raw):
    raw["gains"]["K1"] = -1
    _expect(raw, r"^one_point\.yaml: gains\.K1: must be positive, got -1$")


def test_unknown_keys_name_the_allowed_ones(raw):
    raw["camera"][True]["intrinsics"]["focal"] = 0.008
    _expect(
        raw,
        r"^one_point\.yaml: camera\.true\.intrinsics\.focal: unknown key 'focal'"
        r" \(allowed: au, av, u0, v0, skew\)$",
    )


def test_unknown_key_in_file(tmp_path):
    text = ONE_POINT.read_text(encoding="utf-8").replace("  when_full: keep", "  when_ful: keep")
    path = tmp_path / "typo.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError, match=r"typo\.yaml: frames\.when_ful: unknown key 'when_ful'"):
        load_config(path)


def test_several_problems_are_counted(raw):
    del raw["sampling_period"]
    raw["frames"]["k"] = 0
    _expect(raw, r"sampling_period: missing required key \(and 1 more: frames\.k\)")


def test_no_large_value_in_a_message(config):
    with pytest.raises(ConfigError) as info:
        config.replace(**{"gains.Gamma": [5000.0] * 10_000})
    assert len(str(info.value)) < 300
    with pytest.raises(ConfigError) as info:
        config.replace(**{"features.points.true": "x" * 100_000})
    assert len(str(info.value)) < 300


@pytest.mark.parametrize(
    ("text", "hint"),
    [("1.0e5", "write 1.0e+5"), ("1e-5", "write 1.0e-5"), ("15e-3", "write 15.0e-3")],
)
def test_yaml_number_hints(tmp_path, text, hint):
    source = ONE_POINT.read_text(encoding="utf-8").replace("  K3: 0.001 ", f"  K3: {text} ")
    path = tmp_path / "hint.yaml"
    path.write_text(source, encoding="utf-8")
    with pytest.raises(
        ConfigError,
        match=rf"gains\.K3: .*YAML 1\.1 reads {re.escape(text)} as text.*{re.escape(hint)}",
    ):
        load_config(path)
    # and the spelling of the hint is a number
    fixed = hint.removeprefix("write ")
    path.write_text(source.replace(f"  K3: {text} ", f"  K3: {fixed} "), encoding="utf-8")
    assert load_config(path).gains.K3 == float(fixed)


# --- bounds --------------------------------------------------------------------------


def test_run_length_is_bounded(config):
    too_long = (MAX_STEPS + 1) * config.sampling_period
    with pytest.raises(ConfigError, match=r"^.*one_point\.yaml: duration: .* at most 100,000"):
        config.replace(duration=too_long, sampled={"duration": 1.0})
    check_run_length(10.0, 0.015)
    with pytest.raises(ConfigError, match=r"--duration: must be a positive, finite number, got 0"):
        check_run_length(0, 0.015, key="--duration")
    with pytest.raises(ConfigError, match=r"--duration: .* at most 100,000"):
        check_run_length(1.0e5, 0.015, key="--duration")
    # just past the bound: the count is not rounded onto it, nor the duration
    with pytest.raises(ConfigError, match=r"1500.01 s is more than 100,000 .* \(100,000.67\)"):
        check_run_length(1500.01, 0.015, key="--duration")
    with pytest.raises(ConfigError, match=r"\(100,000.000007\)"):  # not "(100,000.00)"
        check_run_length(1500.0000001, 0.015)
    with pytest.raises(ConfigError, match=r"positive, finite number, got inf"):
        check_run_length(float("inf"), 0.015)


def test_absurd_torque_limits_are_refused(config):
    with pytest.raises(ConfigError, match=r"sensing\.torque_limits\.no_load_speed_rpm"):
        config.replace(**{"sensing.torque_limits.no_load_speed_rpm": 1.0e-12})
    with pytest.raises(ConfigError, match=r"sensing\.torque_limits: these motors give"):
        config.replace(
            **{
                "sensing.torque_limits.no_load_speed_rpm": 1.0,
                "sensing.torque_limits.motor_power_W": [1.0e5] * 3,
            }
        )


def test_margin_larger_than_the_image_is_refused_for_lines_too():
    for path in (ONE_POINT, LINE):
        with pytest.raises(ConfigError, match=r"image_margin: .* leaves no image"):
            load_config(path).replace(image_margin=250.0)


def test_check_rotation():
    assert check_rotation(np.eye(3), "R", ROTATION_TOL) == 0.0
    with pytest.raises(ConfigError, match=r"R: not a rotation: det R = -1 <= 0"):
        check_rotation(np.diag([1.0, 1.0, -1.0]), "R", ROTATION_TOL)
    with pytest.raises(ConfigError, match=r"R: must be a finite 3x3 array"):
        check_rotation(np.eye(2), "R", ROTATION_TOL)


# --- the YAML reader -----------------------------------------------------------------


def _write(tmp_path, text, name="case.yaml"):
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    return path


def test_duplicate_key_names_the_line(tmp_path):
    lines = ONE_POINT.read_text(encoding="utf-8").splitlines()
    index = next(i for i, line in enumerate(lines) if line.startswith("duration:"))
    lines.insert(index + 1, "duration: 1.0")
    path = _write(tmp_path, "\n".join(lines) + "\n", "twice.yaml")
    with pytest.raises(
        ConfigError,
        match=rf"twice\.yaml: not valid YAML: line {index + 2}, .*"
        r"duplicate key 'duration'",
    ):
        load_config(path)


def test_billion_laughs_is_refused_quickly(tmp_path):
    lines = ["a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 10)]
    text = "\n".join(lines) + "\n" + ONE_POINT.read_text(encoding="utf-8")
    path = _write(tmp_path, text)
    assert path.stat().st_size < 6000
    started = time.perf_counter()
    with pytest.raises(ConfigError, match=r"aliases expand to more than 100000 values"):
        load_config(path)
    assert time.perf_counter() - started < 0.5


def test_recursion_and_deep_nesting_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="an alias refers to a value that contains it"):
        load_config(_write(tmp_path, "a: &a [1, *a]\n"))
    started = time.perf_counter()
    with pytest.raises(ConfigError, match="nested more than 32 levels deep"):
        load_config(_write(tmp_path, "a: " + "[" * 100_000 + "]" * 100_000 + "\n"))
    assert time.perf_counter() - started < 5.0


def test_merge_key_override_is_accepted(tmp_path):
    text = ONE_POINT.read_text(encoding="utf-8")
    truth = "    intrinsics: {au: 2182.0, av: 2186.0, u0: 340.0, v0: 199.0}"
    estimate = "    intrinsics: {au: 2000.0, av: 2000.0, u0: 300.0, v0: 300.0}"
    text = text.replace(truth, truth.replace("intrinsics:", "intrinsics: &k"))
    merged = load_config(
        _write(tmp_path, text.replace(estimate, "    intrinsics: {<<: *k, au: 5.0}"))
    )
    intrinsics = merged.camera.initial_estimate.intrinsics
    assert (intrinsics.au, intrinsics.av, intrinsics.u0) == (5.0, 2186.0, 340.0)
    twice = text.replace(estimate, "    intrinsics: {<<: *k, au: 5.0, au: 6.0}")
    with pytest.raises(ConfigError, match="duplicate key 'au'"):
        load_config(_write(tmp_path, twice))


@pytest.mark.parametrize(
    "tag", ["!!python/object/apply:os.system ['true']", "!!python/name:os.system", "!custom x"]
)
def test_tags_are_refused(tmp_path, tag):
    text = ONE_POINT.read_text(encoding="utf-8").replace(
        "experiment: one_point", f"experiment: {tag}"
    )
    with pytest.raises(ConfigError, match=r"case\.yaml: not valid YAML: line \d+.*is not allowed"):
        load_config(_write(tmp_path, text))


def test_encoding_and_file_errors_name_the_file(tmp_path):
    text = "# Expérience A\n" + ONE_POINT.read_text(encoding="utf-8")
    with pytest.raises(ConfigError, match=r"latin\.yaml: not UTF-8 text: byte 0xe9 at offset"):
        load_config(_write(tmp_path, text.encode("latin-1"), "latin.yaml"))
    assert load_config(_write(tmp_path, b"\xef\xbb\xbf" + text.encode(), "bom.yaml")).frames.k == 19
    with pytest.raises(ConfigError, match=r"missing\.yaml: cannot read the file"):
        load_config(tmp_path / "missing.yaml")
    with pytest.raises(ConfigError, match=r"empty\.yaml: the file is empty"):
        load_config(_write(tmp_path, "", "empty.yaml"))
    with pytest.raises(ConfigError, match=r"nul\.yaml: not valid YAML: character #x0000"):
        load_config(_write(tmp_path, "a: 1\nb\0: 2\n", "nul.yaml"))


def test_the_bounds_table_of_the_docstring_is_the_code():
    table = vslib.config.__doc__.split("The values:")[1].split("The YAML reader")[0]
    rows = re.findall(r"(MAX_[A-Z_]+|NO_LOAD_SPEED_RPM)\s+(\([^)]*\)|[0-9_.e+]+)", table)
    assert len(rows) == 22
    for name, value in rows:
        assert getattr(vslib.config, name) == ast.literal_eval(value), name


def test_a_long_vector_gain_is_refused_without_forming_its_matrix(config):
    # the diagonal matrix of 10,000 entries would take 800 MB
    tracemalloc.start()
    try:
        with pytest.raises(ConfigError, match="gains.Gamma"):
            config.replace(**{"gains.Gamma": [5000.0] * 10_000})
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 50e6
