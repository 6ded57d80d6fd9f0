"""The ``vslib`` command: ``check`` and ``run``, their exit codes, and outputs that never
look finished when they are not (`vslib.outputs.atomic_directory`).

Exit codes (`vslib.cli`): 0 the run completed (converged or not), 2 bad input, 3 the run
stopped. Everything runs in-process through `vslib.cli.main` except ``python -m vslib``.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vslib import cli
from vslib.errors import VslibError
from vslib.outputs import RUN_FILES, atomic_directory, check_output_folder
from vslib.simulate import STOP_STATUSES

REPO_ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = sorted((REPO_ROOT / "data" / "experiments").glob("*.yaml"))
ONE_POINT = REPO_ROOT / "data" / "experiments" / "one_point.yaml"


def strict_json(path):
    """Parse ``path`` as strict JSON: NaN and infinities are refused."""

    def refuse(constant):
        raise ValueError(f"{path} is not strict JSON: {constant}")

    return json.loads(Path(path).read_text(encoding="utf-8"), parse_constant=refuse)


def mutated(tmp_path, old, new, name="mutated.yaml"):
    """A copy of one_point.yaml with the line that starts with ``old`` replaced."""
    lines = ONE_POINT.read_text(encoding="utf-8").splitlines(keepends=True)
    hits = [i for i, line in enumerate(lines) if line.startswith(old)]
    assert len(hits) == 1, f"{old!r} starts {len(hits)} lines of {ONE_POINT.name}"
    lines[hits[0]] = new + "\n"
    path = tmp_path / name
    path.write_text("".join(lines), encoding="utf-8")
    return path


def _write(path, data):
    """Write ``data`` (bytes) to ``path``; return the path."""
    path.write_bytes(data)
    return path


def snapshot(directory):
    """Relative path -> bytes of every file under ``directory``."""
    directory = Path(directory)
    return {
        str(p.relative_to(directory)): p.read_bytes() for p in directory.rglob("*") if p.is_file()
    }


def leftovers(parent):
    """Hidden staging folders (``.NAME.partial-*``, ``.NAME.old-*``) under ``parent``."""
    return sorted(p.name for p in Path(parent).iterdir() if p.name.startswith("."))


def test_experiment_files_exist():
    assert len(EXPERIMENTS) == 4, [p.name for p in EXPERIMENTS]


def test_check_accepts_the_experiment_files(capsys):
    code = cli.main(["check", *map(str, EXPERIMENTS)])
    out, err = capsys.readouterr()
    assert code == cli.EXIT_OK, err
    assert err == ""
    for path in EXPERIMENTS:
        assert f"{path}: ok" in out
        # the experiment line names the file's experiment and what it runs on
        line = next(x for x in out.splitlines() if x.strip().startswith(f"experiment {path.stem}:"))
        assert "joints" in line


def test_check_names_the_dotted_key_of_a_bad_file(tmp_path, capsys):
    bad = mutated(tmp_path, "  K1: ", "  K1: 40\n  K9: 1")
    code = cli.main(["check", str(ONE_POINT), str(bad)])
    out, err = capsys.readouterr()
    assert code == cli.EXIT_BAD_INPUT
    assert f"{ONE_POINT}: ok" in out  # the good file is still checked and reported
    assert f"{bad}: ok" not in out
    assert "gains.K9" in err and err.count(str(bad)) == 1  # the file named once


@pytest.mark.parametrize(
    ("command", "path", "expected"),
    [
        ("run", "sweeps/one_point.yaml", "this is a sweep spec (it has sweep, uncertainty)"),
        ("sweep", "experiments/one_point.yaml", "this is an experiment file (it has robot,"),
        ("check", "baselines.yaml", "this is a baselines file (it has roa, p3p, gamma_sweep)"),
        ("sweep", "timing.yaml", "this is a timing-grids file"),
    ],
)
def test_a_file_of_another_kind_is_named_with_what_reads_it(capsys, command, path, expected):
    """Before: "unknown key 'sweep'" (or 'robot'), the first key of the wrong kind."""
    code = cli.main([command, str(REPO_ROOT / "data" / path)])
    err = capsys.readouterr().err
    assert code == cli.EXIT_BAD_INPUT and expected in err and "read it with" in err
    assert "unknown key" not in err


def test_the_other_loaders_name_a_file_of_another_kind():
    from vslib import baselines, multirate

    with pytest.raises(VslibError, match="this is a timing-grids file .* not a baselines file"):
        baselines.load_baselines(REPO_ROOT / "data" / "timing.yaml")
    with pytest.raises(VslibError, match="this is an experiment file .* read it with vslib run"):
        multirate.load_timing_grids(ONE_POINT)


def test_check_names_the_key_of_a_wrong_type(tmp_path, capsys):
    bad = mutated(tmp_path, "  K1: ", "  K1: forty")
    assert cli.main(["check", str(bad)]) == cli.EXIT_BAD_INPUT
    assert "gains.K1" in capsys.readouterr().err


def test_run_writes_a_finished_folder(tmp_path, capsys):
    out_dir = tmp_path / "out"
    (tmp_path / "sub").mkdir()
    given = tmp_path / "sub" / ".." / "out"  # printed resolved
    # 0.31 s is 20.7 periods of 0.015 s: the sampled loop stops at 0.3 s, and says why
    code = cli.main(
        ["run", str(ONE_POINT), "--mode", "sampled", "--duration", "0.31", "--out", str(given)]
    )
    out, err = capsys.readouterr()
    assert code == cli.EXIT_OK, err
    summary = strict_json(out_dir / "summary.json")
    assert summary["status"] not in STOP_STATUSES
    assert f"status: {summary['status']}" in out
    assert summary["time_to_1px_s"] is None and "time_to_1px_s: null\n" in out  # as the JSON
    assert f"duration_s: {summary['duration_s']:.6g}\n" in out
    assert (
        "steps whole sampling periods: 20 of 0.015 s, the last within the 0.31 s of --duration"
        in out
    )
    assert out.endswith(f"written: {out_dir.resolve()}\n")
    assert summary["mode"] == "sampled"
    assert summary["experiment"] == "one_point"
    assert summary["duration_s"] == pytest.approx(0.3)
    with np.load(out_dir / "arrays.npz") as arrays:
        assert arrays["t"][-1] == pytest.approx(0.3)
        assert arrays["q"].shape[0] == arrays["t"].size
        assert np.isfinite(arrays["y"]).all()
    for name in ("image_error.png", "lyapunov.png"):
        assert (out_dir / name).stat().st_size > 0, name
    assert leftovers(tmp_path) == [], "a staging folder was left behind"


def test_run_that_stops_exits_3_with_its_status(tmp_path, capsys):
    config = mutated(tmp_path, "  K1: ", "  K1: 1.0e+12")
    out_dir = tmp_path / "out"
    code = cli.main(
        ["run", str(config), "--mode", "sampled", "--duration", "0.3", "--out", str(out_dir)]
    )
    out, _ = capsys.readouterr()
    assert code == cli.EXIT_STOPPED
    summary = strict_json(out_dir / "summary.json")
    assert summary["status"] == "non_finite"
    assert "status: non_finite" in out
    assert summary["duration_s"] < 0.3
    assert "note:" not in out  # a stop is no rounding to whole periods
    assert (out_dir / "arrays.npz").exists()
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize(
    ("make_args", "expected"),
    [
        pytest.param(
            lambda tmp: ["run", str(ONE_POINT), "--duration", "0"], "--duration", id="duration-0"
        ),
        pytest.param(
            lambda tmp: ["run", str(ONE_POINT), "--duration", "-1"], "--duration", id="negative"
        ),
        pytest.param(  # the file's own sampled.duration: named as the key, not as --duration
            lambda tmp: [
                "run",
                str(mutated(tmp, "  duration: 8.0", "  duration: 0.01")),
                "--mode",
                "sampled",
            ],
            "mutated.yaml: sampled.duration: 0.01 s is shorter than one sampling period",
            id="file-sampled-duration-shorter-than-a-period",
        ),
        pytest.param(
            lambda tmp: ["run", str(mutated(tmp, "  K1: ", "  K1: 40\n  K9: 1"))],
            "gains.K9",
            id="unknown-key",
        ),
        pytest.param(
            lambda tmp: ["run", str(tmp / "missing.yaml")], "missing.yaml", id="missing-file"
        ),
        pytest.param(  # no sampling period fits: the run would be its first sample only
            lambda tmp: ["run", str(ONE_POINT), "--mode", "sampled", "--duration", "0.01"],
            "--duration: 0.01 s is shorter than one sampling period (0.015 s)",
            id="shorter-than-a-period",
        ),
        pytest.param(  # the exact and sampled plants draw no noise: a seed did nothing
            lambda tmp: ["run", str(ONE_POINT), "--mode", "sampled", "--seed", "3"],
            "--seed: only the pybullet plant",
            id="seed-without-noise",
        ),
        pytest.param(
            lambda tmp: ["run", str(_write(tmp / "binary.yaml", b"\x89PNG\r\n\x1a\n\x00\x01"))],
            "UTF-8",
            id="not-text",
        ),
        pytest.param(
            lambda tmp: ["run", str(_write(tmp / "broken.yaml", b"gains: [1, 2\n"))],
            "YAML",
            id="not-yaml",
        ),
    ],
)
def test_bad_input_exits_2_and_leaves_the_folder(tmp_path, capsys, make_args, expected):
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    (out_dir / "summary.json").write_text('{"status": "converged"}', encoding="utf-8")
    before = snapshot(out_dir)
    code = cli.main([*make_args(tmp_path), "--out", str(out_dir)])
    out, err = capsys.readouterr()
    assert code == cli.EXIT_BAD_INPUT
    assert expected in err
    assert err.startswith("vslib run: error:")
    assert "Traceback" not in err and out == ""
    assert snapshot(out_dir) == before
    assert leftovers(tmp_path) == []


def test_unknown_mode_is_refused_by_the_parser(capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main(["run", str(ONE_POINT), "--mode", "bogus"])
    assert stop.value.code == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "bogus" in err and "sampled" in err


@pytest.mark.parametrize("seed", ["-1", "abc"])
def test_a_seed_numpy_cannot_take_is_refused_by_the_parser(capsys, seed):
    with pytest.raises(SystemExit) as stop:
        cli.main(["run", str(ONE_POINT), "--mode", "pybullet", "--seed", seed])
    assert stop.value.code == cli.EXIT_BAD_INPUT
    assert f"--seed: must be a non-negative integer, got '{seed}'" in capsys.readouterr().err


def test_a_seed_without_pixel_noise_is_said_to_change_nothing(capsys):
    pytest.importorskip("pybullet")
    argv = ["run", str(ONE_POINT), "--mode", "pybullet", "--duration", "0.03", "--seed", "4"]
    assert cli.main(argv) == cli.EXIT_OK
    assert "note: --seed changes nothing here: the file's sensing.pixel_noise_std is 0" in (
        capsys.readouterr().out
    )


def test_the_pybullet_seed_is_recorded_in_the_summary():
    pytest.importorskip("pybullet")
    from vslib.outputs import run_experiment

    outcome = run_experiment(ONE_POINT, "pybullet", duration=0.03, seed=5)
    assert outcome.summary["seed"] == 5 and outcome.summary["mode"] == "pybullet"
    assert run_experiment(ONE_POINT, "sampled", duration=0.03).summary["seed"] is None
    with pytest.raises(VslibError, match="seed: must be a non-negative integer, got -2"):
        run_experiment(ONE_POINT, "pybullet", duration=0.03, seed=-2)


def test_an_interrupt_ends_without_a_traceback(monkeypatch, capsys):
    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "check", interrupted)
    assert cli.main(["check", str(ONE_POINT)]) == cli.EXIT_INTERRUPTED == 130
    assert capsys.readouterr().err == "vslib check: interrupted\n"


def test_a_broken_pipe_that_is_not_the_output_is_an_error(monkeypatch):
    """Only a closed standard output is quiet: another pipe's failure is a bug to see."""

    def other_pipe(args):
        raise BrokenPipeError("a worker's pipe")

    monkeypatch.setattr(cli, "check", other_pipe)
    monkeypatch.setattr(sys, "argv", ["vslib", "check", str(ONE_POINT)])
    with pytest.raises(BrokenPipeError, match="a worker's pipe"):
        cli.entry_point()


def test_a_reader_that_closes_the_pipe_gets_no_traceback():
    """``vslib check ... | head -1``: the pipe closes before the command writes."""
    command = [sys.executable, "-m", "vslib", "check", *map(str, EXPERIMENTS)]
    process = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO_ROOT
    )
    with process:
        process.stdout.close()  # before it has imported vslib, long before it prints
        err = process.stderr.read().decode()
        assert process.wait(timeout=60) == cli.EXIT_BROKEN_PIPE
    assert "Traceback" not in err and "BrokenPipeError" not in err, err


def test_python_m_vslib_help():
    done = subprocess.run(
        [sys.executable, "-m", "vslib", "--help"],
        capture_output=True,
        text=True,
        cwd=REPO_ROOT,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    for command in ("check", "run", "notebooks"):
        assert command in done.stdout
    assert "examples:" in done.stdout and "exit codes:" in done.stdout
    assert "``" not in done.stdout  # no reStructuredText in the help


def test_version(capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.startswith("vslib ")


def test_atomic_directory_keeps_the_old_folder_on_failure(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "summary.json").write_text("old", encoding="utf-8")
    (target / "arrays.npz").write_text("old", encoding="utf-8")
    before = snapshot(target)
    with pytest.raises(RuntimeError, match="killed halfway"):
        with atomic_directory(target) as partial:
            assert partial.parent == target.parent and partial != target
            (partial / "summary.json").write_text("new", encoding="utf-8")
            raise RuntimeError("killed halfway")
    assert snapshot(target) == before
    assert leftovers(tmp_path) == []


def test_atomic_directory_replaces_the_whole_folder_on_success(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "summary.json").write_text("old", encoding="utf-8")  # an earlier output
    (target / "lyapunov.pdf").write_text("old", encoding="utf-8")
    with atomic_directory(target) as partial:
        (partial / "summary.json").write_text("new", encoding="utf-8")
        assert snapshot(target)["summary.json"] == b"old"  # nothing shows before the end
    assert snapshot(target) == {"summary.json": b"new"}  # no mix of old and new files
    assert leftovers(tmp_path) == []


OUT_KINDS = {
    "folder of other files": ("thesis.tex",),
    "an output and a file of mine": ("summary.json", "arrays.npz", "notes.txt"),
    "hidden file only": (".gitkeep",),
    "file": ("thesis.tex",),
    "current folder": ("summary.json",),
    "folder of the config": ("summary.json",),
    "under a file": ("thesis.tex",),
}


@pytest.mark.parametrize("command", ["run", "sweep"])
@pytest.mark.parametrize("kind", list(OUT_KINDS))
def test_out_never_replaces_what_vslib_did_not_write(tmp_path, capsys, monkeypatch, command, kind):
    """``--out`` replaces its folder whole, so a file, a folder that holds anything vslib
    does not write there (a summary.json beside it included), and a folder holding the
    working directory or the file being run are refused before anything runs."""
    mine = tmp_path / "mine"
    mine.mkdir()
    for name in OUT_KINDS[kind]:
        (mine / name).write_text("mine", encoding="utf-8")
    spec = REPO_ROOT / "data" / "sweeps" / "one_point.yaml"
    config = {"run": ONE_POINT, "sweep": spec}[command]
    if kind == "folder of the config":
        config = mine / config.name
        config.write_text(
            {"run": ONE_POINT, "sweep": spec}[command]
            .read_text(encoding="utf-8")
            .replace("../experiments/", str(REPO_ROOT / "data" / "experiments") + "/"),
            encoding="utf-8",
        )
    target = {
        "file": mine / "thesis.tex",
        "current folder": ".",
        "under a file": mine / "thesis.tex" / "sub",
    }.get(kind, mine)
    monkeypatch.chdir(mine if kind == "current folder" else tmp_path)
    before = snapshot(mine)
    argv = {
        "run": ["run", str(config), "--duration", "0.1"],
        "sweep": ["sweep", str(config), "--runs", "2", "--scheduler", "synchronous"],
    }[command]
    code = cli.main([*argv, "--out", str(target)])
    out, err = capsys.readouterr()
    assert code == cli.EXIT_BAD_INPUT, err
    assert err.startswith(f"vslib {command}: error: --out:") and "Traceback" not in err
    expected = {
        "file": "is a file",
        "current folder": "the working directory",
        "folder of the config": config.name,
        "an output and a file of mine": "did not write (notes.txt)",  # only what is not ours
        "hidden file only": "(.gitkeep)",
        "under a file": "thesis.tex is a file, so no folder can be made under it",
    }
    assert expected.get(kind, "(thesis.tex)") in err
    assert snapshot(mine) == before and out == ""


def test_out_replaces_an_earlier_output_and_an_empty_folder(tmp_path, capsys):
    """A run into an empty folder; what it wrote (PDF and PNG figures) is an earlier
    output that the next run may replace: every file is one of `RUN_FILES`."""
    out_dir = tmp_path / "empty"
    out_dir.mkdir()
    argv = ["run", str(ONE_POINT), "--duration", "0.1", "--out", str(out_dir)]
    assert cli.main(argv) == cli.EXIT_OK, capsys.readouterr().err
    written = {path.name for path in out_dir.iterdir()}
    assert {"summary.json", "arrays.npz", "image_error.pdf", "lyapunov.png"} <= written
    assert written <= set(RUN_FILES)
    assert check_output_folder(out_dir, "--out") == out_dir.resolve()
    assert leftovers(tmp_path) == []


def test_a_missing_extra_exits_2_with_the_install_hint(monkeypatch, capsys):
    import builtins

    import vslib.urdf
    from vslib.errors import MissingExtraError

    real_import = builtins.__import__

    def no_pybullet(name, *args, **kwargs):
        if name == "pybullet":
            raise ImportError("No module named 'pybullet'")
        return real_import(name, *args, **kwargs)

    monkeypatch.delitem(sys.modules, "pybullet", raising=False)
    monkeypatch.setattr(builtins, "__import__", no_pybullet)
    with pytest.raises(MissingExtraError, match=r"pip install -e '\.\[pybullet\]'"):
        vslib.urdf.import_pybullet()
    code = cli.main(["run", str(ONE_POINT), "--mode", "pybullet", "--duration", "0.1"])
    err = capsys.readouterr().err
    assert code == cli.EXIT_BAD_INPUT
    assert "pybullet is not installed" in err and "Traceback" not in err


def test_atomic_directory_creates_a_missing_target(tmp_path):
    target = tmp_path / "a" / "b"
    with atomic_directory(target) as partial:
        (partial / "x").write_text("1", encoding="utf-8")
    assert snapshot(target) == {"x": b"1"}
    assert leftovers(target.parent) == []


def test_the_note_on_whole_periods_names_where_the_duration_came_from():
    from vslib.outputs import RunOutcome

    summary = {"mode": "sampled", "duration_s": 7.995}
    ran = RunOutcome(summary, None, False, requested_s=8.0, period_s=0.015)
    note = cli._whole_periods_note(ran, given=False)
    assert note.endswith("533 of 0.015 s, the last within the 8 s of the file's sampled.duration")
    # the duration asked is printed in full: 0.29999999 s is not 0.3 s (20 periods)
    close = RunOutcome({**summary, "duration_s": 0.285}, None, False, 0.29999999, 0.015)
    assert "19 of 0.015 s, the last within the 0.29999999 s of --duration" in (
        cli._whole_periods_note(close, given=True)
    )
    whole = RunOutcome({**summary, "duration_s": 0.3}, None, False, 0.3, 0.015)
    stopped = RunOutcome({**summary, "duration_s": 0.1}, None, True, 0.3, 0.015)
    continuous = RunOutcome({**summary, "duration_s": 0.1}, None, False, 0.3, None)
    assert [cli._whole_periods_note(o, given=True) for o in (whole, stopped, continuous)] == [
        None
    ] * 3
