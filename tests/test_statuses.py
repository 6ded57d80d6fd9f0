"""The simulator always returns a status: every case found by trying
vslib as a new user would, each reproduced from an edited experiment file.

Each run must end in a documented status (`vslib.simulate.STATUSES`) with a message that
names the cause, finite per-sample arrays up to the stop, and a strict-JSON summary
(``null`` where a number is undefined, never ``NaN`` or ``Infinity``). Also: the same
config and seed give bitwise-identical arrays in two processes.

The modified systems are built from plain YAML: the experiment file is read with
`yaml.safe_load`, edited as a dict, written back and given to the builders by path, so
these tests do not depend on the config module's internal API.
"""

import json
import math
import os
import subprocess
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from vslib.checks import summarize, summarize_line
from vslib.errors import ConfigError, SimulationInputError
from vslib.experiments import build_line_system, build_point_system
from vslib.simulate import STATUSES, STOP_STATUSES, simulate

REPO_ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = REPO_ROOT / "data" / "experiments"
ONE_POINT = "one_point.yaml"
THREE_POINTS = "three_points.yaml"
LINE = "line.yaml"

#: The per-sample arrays of a result (each has one row per entry of ``t``).
PER_SAMPLE = "t q qd theta_hat y tau depth depth_hat V Vdot Vdot_predicted".split()

#: Words of which a message of each status must contain at least one: it names the cause.
CAUSE_WORDS = {
    "completed": ("reached",),
    "left_image": ("image",),
    "behind_camera": ("behind",),
    "estimated_depth_nonpositive": ("depth",),
    "non_finite": ("finite", "overflow", "blew up", "domain", "nan", "inf", "invalid"),
    "solver_failed": ("solver", "step", "singular"),
    "feature_lost": ("lost", "blob", "line", "sign", "chord"),
}


# -- helpers ---------------------------------------------------------------------------
def read_yaml(name):
    return yaml.safe_load((EXPERIMENTS / name).read_text())


def write_config(tmp_path, name, edit=None):
    """``data/experiments/name`` edited by ``edit(dict)`` and written to ``tmp_path``.

    `yaml.safe_dump` writes floats that YAML 1.1 reads back as floats (``1.0e+12``).
    """
    config = read_yaml(name)
    if edit is not None:
        edit(config)
    path = tmp_path / "x.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path, config


def build(tmp_path, name, edit=None, mode="continuous", line=False):
    """The system of an edited experiment file; in sampled or pybullet mode with the
    configuration's ``sampled.gain_scale`` (how the notebooks run those modes)."""
    path, config = write_config(tmp_path, name, edit)
    scale = 1.0
    if mode != "continuous":
        scale = float(config.get("sampled", {}).get("gain_scale", 1.0))
    builder = build_line_system if line else build_point_system
    return builder(path, gain_scale=scale)


def set_gain(key, value):
    def edit(config):
        config["gains"][key] = value

    return edit


def _refuse_constant(text):
    raise AssertionError(f"summary.json is not strict JSON: it contains {text}")


def check_result(system, result, tmp_path, duration, allowed=STATUSES, line=False):
    """The contract of section 4; returns the parsed summary."""
    assert result.status in STATUSES, (result.status, result.message)
    assert result.status in allowed, (result.status, result.message)
    message = result.message.lower()
    assert any(word in message for word in CAUSE_WORDS[result.status]), result.message
    if result.status != "completed":
        assert "t = " in result.message, f"the message names no time: {result.message!r}"
    count = result.t.size
    # a run may keep no sample (every logged quantity at t = 0 not finite), but only a
    # run that stopped
    assert count >= 1 or result.status in STOP_STATUSES, result.message
    for name in PER_SAMPLE:
        array = getattr(result, name)
        assert array.shape[0] == count, (name, array.shape, count)
        assert np.all(np.isfinite(array)), f"{name} is not finite ({result.message})"
    if count:
        assert result.t[0] == 0.0
        assert np.all(np.diff(result.t) > 0)
        assert result.t[-1] <= duration + 1e-9
    record = (summarize_line if line else summarize)(system, result)
    result.save(tmp_path / "out", summary=record)
    text = (tmp_path / "out" / "summary.json").read_text()
    summary = json.loads(text, parse_constant=_refuse_constant)
    assert summary["simulator_status"] == result.status
    assert summary["status"] in (*STATUSES, "converged", "not_converged")
    with np.load(tmp_path / "out" / "arrays.npz") as saved:
        for name in PER_SAMPLE:
            assert np.array_equal(saved[name], getattr(result, name)), name
    return summary


# -- 1. continuous mode, frames every camera period -----------------------------------
def test_frame_spacing_of_one_camera_period_runs_to_the_end(tmp_path):
    """Was ``ValueError: Values in t_eval are not within t_span``: the segment end
    ``11 x 0.015`` is one ulp below the logging point ``33 x 0.005``."""

    def edit(config):
        config["frames"]["spacing"] = 0.015

    system = build(tmp_path, ONE_POINT, edit)
    result = simulate(system, mode="continuous", duration=0.5)
    check_result(system, result, tmp_path, 0.5, allowed=("completed",))
    assert result.t[-1] == pytest.approx(0.5, abs=1e-12)
    assert 11 * 0.015 < 33 * 0.005  # the segment end that was refused is inside the run
    assert result.frame_t.size >= 12  # frames were stored at 0, 0.015, ..., past 0.165 s


# -- 2. a terminating event before the first logging point of a segment ----------------
def _rotate_estimate_about_optical_axis(degrees):
    def edit(config):
        angle = math.radians(degrees)
        rz = np.array(
            [
                [math.cos(angle), -math.sin(angle), 0.0],
                [math.sin(angle), math.cos(angle), 0.0],
                [0.0, 0.0, 1.0],
            ]
        )
        T_ce = np.array(config["camera"]["initial_estimate"]["T_ce"], dtype=float)
        T_ce[:3, :3] = rz @ T_ce[:3, :3]  # camera z is the optical axis
        config["camera"]["initial_estimate"]["T_ce"] = T_ce.tolist()

    return edit


def test_estimate_rotated_100_degrees_about_the_optical_axis_stops_with_a_status(tmp_path):
    """Was ``AttributeError: 'list' object has no attribute 'size'`` (the point leaves the
    image just after a frame, before the segment's first logging point)."""
    system = build(tmp_path, ONE_POINT, _rotate_estimate_about_optical_axis(100.0))
    result = simulate(system, mode="continuous", duration=0.6)
    check_result(system, result, tmp_path, 0.6, allowed=STOP_STATUSES)


def test_initial_velocity_of_1e6_stops_before_the_first_logging_point(tmp_path):
    """Was ``AttributeError: 'list' object has no attribute 'size'``."""

    def edit(config):
        config["joints"]["initial_velocity"] = [1.0e6, 1.0e6, 1.0e6]

    system = build(tmp_path, ONE_POINT, edit)
    result = simulate(system, mode="continuous", duration=0.2)
    check_result(system, result, tmp_path, 0.2, allowed=STOP_STATUSES)
    log_dt = system.sampling_period / 3.0
    assert result.t[-1] < log_dt  # the event fired before the first logging point


def test_desired_joints_moved_far_are_refused_naming_the_key(tmp_path):
    """Desired joints ``[0.6, 0.9, -1.2]`` (the issue's "desired joints moved far") put
    the goal's image at about (2585, -346) px, outside the image: it used to run into the
    ``AttributeError`` above; section 2 of the issue now has the builder refuse a goal
    outside the image, with an error naming ``joints.desired``."""

    def edit(config):
        config["joints"]["desired"] = [0.6, 0.9, -1.2]

    with pytest.raises(ConfigError, match=r"joints\.desired"):
        build(tmp_path, ONE_POINT, edit)


# -- 3. sampled mode: a gain too large for the hold ------------------------------------
@pytest.mark.parametrize(
    ("name", "key", "value"),
    [(THREE_POINTS, "K1", 1.0e12), (ONE_POINT, "B", 1.0e6)],
    ids=["K1=1e12-three-points", "B=1e6-one-point"],
)
def test_sampled_gain_too_large_for_the_hold_stops_with_a_status(tmp_path, name, key, value):
    """Was ``ValueError: math domain error`` from ``math.cos(inf)`` in an RK4 substep."""
    system = build(tmp_path, name, set_gain(key, value), mode="sampled")
    result = simulate(system, mode="sampled", duration=0.5)
    check_result(system, result, tmp_path, 0.5, allowed=STOP_STATUSES)


# -- 4. Gamma = 1e-300 -----------------------------------------------------------------
@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_tiny_gamma_stops_with_a_status_and_strict_json(tmp_path, mode):
    """Was: continuous mode raised from ``lu_factor`` (NaNs); sampled mode returned
    ``inf`` in ``Vdot`` and wrote ``NaN`` into summary.json."""
    system = build(tmp_path, ONE_POINT, set_gain("Gamma", 1.0e-300), mode=mode)
    result = simulate(system, mode=mode, duration=0.3)
    check_result(system, result, tmp_path, 0.3)


# -- 5. pybullet with B = 1e300 --------------------------------------------------------
def _paper_torque_limits():
    """The stall torques of one_point.yaml's ``sensing.torque_limits`` (N m)."""
    from vslib.plant_pybullet import torque_limits_from_power

    sensing = read_yaml(ONE_POINT)["sensing"]
    ratios = np.array([m / j for m, j in sensing["gear_ratios"]], dtype=float)
    limits = sensing["torque_limits"]
    return torque_limits_from_power(
        np.array(limits["motor_power_W"], dtype=float), ratios, limits["no_load_speed_rpm"]
    )


@pytest.mark.parametrize(
    ("gain_scale", "limits"),
    [
        pytest.param("config", False, id="config-scale-no-limits"),
        pytest.param("config", True, id="config-scale-paper-limits"),
        pytest.param(1.0, False, id="literal-gains-no-limits"),
        pytest.param(1.0, True, id="literal-gains-paper-limits"),
    ],
)
def test_pybullet_with_huge_B_stops_with_a_status(tmp_path, gain_scale, limits):
    """Was: the NaN torque passed the clip and the run died in post-processing."""
    pytest.importorskip("pybullet")
    from vslib.plant_pybullet import SensingOptions, simulate_pybullet

    path, config = write_config(tmp_path, ONE_POINT, set_gain("B", 1.0e300))
    scale = config["sampled"]["gain_scale"] if gain_scale == "config" else gain_scale
    system = build_point_system(path, gain_scale=scale)
    sensing = SensingOptions.ideal("model")
    if limits:
        sensing = sensing.replace(torque_limits=_paper_torque_limits())
    result = simulate_pybullet(system, duration=0.3, sensing=sensing)
    assert result.mode == "pybullet"
    check_result(system, result, tmp_path, 0.3, allowed=STOP_STATUSES)


# -- 6. the config's duration, and summaries of line runs ------------------------------
def test_simulate_without_a_duration_runs_experiment_a_for_the_configs_duration(tmp_path):
    """Was: ``simulate(system)`` ran 3 s instead of the config's 5 s: ``not_converged``."""
    config = read_yaml(ONE_POINT)
    system = build_point_system(EXPERIMENTS / ONE_POINT)
    result = simulate(system)
    summary = check_result(system, result, tmp_path, config["duration"], allowed=("completed",))
    assert result.t[-1] == pytest.approx(config["duration"], abs=1e-12)
    assert summary["duration_s"] == pytest.approx(config["duration"], abs=1e-12)
    assert summary["status"] == "converged"


def test_simulate_without_a_duration_follows_an_edited_duration(tmp_path):
    """Not a constant that happens to match: edit the durations, the runs follow."""

    def edit(config):
        config["duration"] = 0.4
        config["sampled"]["duration"] = 0.3

    continuous = build(tmp_path, ONE_POINT, edit)
    result = simulate(continuous)
    assert result.status == "completed", result.message
    assert result.t[-1] == pytest.approx(0.4, abs=1e-12)
    sampled = build(tmp_path, ONE_POINT, edit, mode="sampled")
    result = simulate(sampled, mode="sampled")
    assert result.status == "completed", result.message
    assert result.t[-1] == pytest.approx(0.3, abs=1e-9)


def test_summaries_of_a_line_run(tmp_path):
    """Was: ``summarize`` on a line run raised a reshape error. ``summarize`` gives the
    line record (that of ``summarize_line``), and ``summarize_line`` does not raise."""
    system = build_line_system(EXPERIMENTS / LINE)
    result = simulate(system, duration=0.3)
    line_summary = check_result(system, result, tmp_path, 0.3, line=True)
    record = summarize(system, result)
    for key in ("final_normal_error", "final_angle_error_deg", "min_rank_L", "parameterization"):
        assert key in record, key
    assert set(record) == set(summarize_line(system, result))
    assert record["final_error_px"] == line_summary["final_error_px"]
    json.loads(json.dumps(record, allow_nan=False))
    # the points' image_error has no meaning for a line: a clear error, not a reshape's
    with pytest.raises(SimulationInputError, match="line_errors"):
        result.image_error  # noqa: B018


@pytest.mark.parametrize("config", [LINE, "one_point.yaml"])
def test_a_run_without_samples_has_the_keys_of_a_full_one(config):
    """A run stopped before its first sample gives None for every number, under the same
    keys as a run that has them (a line's record lacked five of its keys)."""
    system = (build_line_system if config == LINE else build_point_system)(EXPERIMENTS / config)
    result = simulate(system, duration=0.1)
    per_sample = "t q qd theta_hat y tau depth depth_hat V Vdot Vdot_predicted".split()
    empty = replace(result, **{name: getattr(result, name)[:0] for name in per_sample})
    full_record, empty_record = summarize(system, result), summarize(system, empty)
    assert set(empty_record) == set(full_record)
    numbers = {key for key, value in full_record.items() if isinstance(value, float)}
    assert all(empty_record[key] is None for key in numbers - {"wall_time_s", "duration_s"})


# -- same config and seed, two processes ------------------------------------------------
_RUN_SCRIPT = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    from vslib.experiments import build_point_system
    from vslib.simulate import simulate

    out = Path(sys.argv[1])
    config = Path(sys.argv[2])
    continuous = build_point_system(config)
    simulate(continuous, mode="continuous", duration=0.3).save(out / "continuous")
    sampled = build_point_system(config, gain_scale=5.0e-4)
    simulate(sampled, mode="sampled", duration=0.6).save(out / "sampled")
    if sys.argv[3] == "1":
        from vslib.plant_pybullet import SensingOptions, simulate_pybullet

        sensing = SensingOptions.ideal("model").replace(pixel_noise_std=0.5)
        result = simulate_pybullet(sampled, duration=0.3, sensing=sensing, seed=7)
        result.save(out / "pybullet")
    """
)


def test_same_config_and_seed_give_bitwise_identical_arrays_in_two_processes(tmp_path):
    try:
        import pybullet  # noqa: F401

        with_pybullet = "1"
    except ImportError:
        with_pybullet = "0"
    config = EXPERIMENTS / ONE_POINT
    runs = []
    for index in range(2):
        env = dict(os.environ, PYTHONHASHSEED=str(index + 1), MPLBACKEND="Agg")
        out = tmp_path / f"process{index}"
        command = [sys.executable, "-c", _RUN_SCRIPT, str(out), str(config), with_pybullet]
        process = subprocess.Popen(command, cwd=REPO_ROOT, env=env, stderr=subprocess.PIPE)
        runs.append((out, process))
    for _, process in runs:
        _, stderr = process.communicate(timeout=120)
        assert process.returncode == 0, stderr.decode()
    modes = ["continuous", "sampled"] + (["pybullet"] if with_pybullet == "1" else [])
    for mode in modes:
        with (
            np.load(runs[0][0] / mode / "arrays.npz") as first,
            np.load(runs[1][0] / mode / "arrays.npz") as second,
        ):
            assert sorted(first.files) == sorted(second.files)
            assert first["t"].size > 10, mode
            for name in first.files:
                assert first[name].dtype == second[name].dtype, (mode, name)
                assert np.array_equal(first[name], second[name], equal_nan=True), (mode, name)


def test_continuous_run_too_stiff_for_the_solver_ends_as_solver_failed(tmp_path):
    """Was: with B = 1e6 on one point Radau's steps shrank to 1e-12 s and the run went on
    for hours; now the evaluation budget ends it with a status naming the cause."""
    import vslib

    config = vslib.load_config(EXPERIMENTS / ONE_POINT).replace(**{"gains.B": 1.0e6})
    system = vslib.build_system(config)
    result = simulate(system, duration=0.001, max_evaluations=2000)
    assert result.status == "solver_failed"
    assert "2,000 times" in result.message and "stiff" in result.message
    check_result(system, result, tmp_path, 0.001, allowed=STOP_STATUSES)


def test_the_evaluation_budget_leaves_ordinary_runs_alone():
    """Experiment A takes a few hundred evaluations per second: far inside the default
    budget, while the same run with a budget of 50 evaluations is stopped."""
    system = build_point_system(EXPERIMENTS / ONE_POINT)
    assert simulate(system, duration=0.5).status == "completed"
    starved = simulate(system, duration=0.5, max_evaluations=50)
    assert starved.status == "solver_failed" and "50 times" in starved.message
