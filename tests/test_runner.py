"""The notebook runner (`vslib notebooks`): atomic outputs, failures, parameters, kernels.

The end-to-end tests run tiny synthetic notebooks (one kernel start each), not the
project's notebooks: those are in tests/test_notebooks.py.
"""

import asyncio
import io
import json
import os
import re
import signal
import subprocess
import sys
import time
from contextlib import redirect_stdout
from pathlib import Path

import pytest

from vslib import cli, runner
from vslib.processes import available_cores

nbformat = pytest.importorskip("nbformat")
pytest.importorskip("papermill")

#: Written by every synthetic notebook: a figure shown inline and saved, a folder, a summary.
WRITES = """
import json, os, pathlib
import matplotlib
import matplotlib.pyplot as plt
out = pathlib.Path(output_dir)
fig, ax = plt.subplots()
ax.plot([0, 1], [0, 1])
fig.savefig(out / f"{stem}.png")
(out / f"{stem}_run").mkdir()
(out / f"{stem}_run" / "arrays.txt").write_text("new")
(out / "summary.json").write_text(json.dumps({"label": label, "count": count,
                                                "backend": matplotlib.get_backend(),
                                                "processes": os.environ.get("VSLIB_PROCESSES"),
                                                "cwd": os.getcwd()}))
"""


def write_notebook(path, body, *, stem):
    cells = [
        nbformat.v4.new_code_cell(
            f"output_dir = '.'\nstem = {stem!r}\nlabel = 'default'\ncount = 0",
            metadata={"tags": ["parameters"]},
        ),
        nbformat.v4.new_code_cell(WRITES),
        *(nbformat.v4.new_code_cell(source) for source in body),
    ]
    notebook = nbformat.v4.new_notebook(cells=cells)
    notebook.metadata["kernelspec"] = {
        "name": "python3",
        "display_name": "Python 3",
        "language": "python",
    }
    nbformat.write(notebook, path)


def populate_old_outputs(target):
    """What an earlier, finished run of ``b_fails`` left: its figure, folder, summary."""
    (target / "summaries").mkdir(parents=True)
    (target / "b_fails.png").write_text("old figure")
    (target / "b_fails_run").mkdir()
    (target / "b_fails_run" / "arrays.txt").write_text("old")
    (target / "summaries" / "b_fails.json").write_text('{"old": true}')


def tree(folder):
    """Every file below ``folder`` with its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One `vslib notebooks -j 2` run over a good and a failing notebook, through cli.main."""
    root = tmp_path_factory.mktemp("runner")
    notebooks = root / "notebooks"
    notebooks.mkdir()
    write_notebook(notebooks / "a_ok.ipynb", ["print('a ran')"], stem="a_ok")
    write_notebook(
        notebooks / "b_fails.ipynb",
        ["raise RuntimeError('planted failure after writing the files')"],
        stem="b_fails",
    )
    target = root / "figures"
    populate_old_outputs(target)
    before = tree(target)
    argv = [
        "notebooks",
        "--notebook-dir",
        str(notebooks),
        "--output-dir",
        str(target),
        "--executed-dir",
        str(root / "executed"),
        "--no-progress",
        "--jobs",
        "2",
        "-p",
        "label=from the command line",
        "-p",
        "count=3",
    ]
    saved = os.environ.get("MPLBACKEND")
    saved_processes = os.environ.pop("VSLIB_PROCESSES", None)
    os.environ["VSLIB_PROCESSES"] = ""  # empty counts as unset: the runner's own share
    os.environ["MPLBACKEND"] = "Agg"  # as in CI: must not reach the kernels
    stdout = io.StringIO()
    cwd = os.getcwd()
    try:
        with redirect_stdout(stdout):
            code = cli.main(argv)
        processes_after = os.environ.get("VSLIB_PROCESSES")
    finally:
        os.environ.pop("MPLBACKEND") if saved is None else os.environ.update(MPLBACKEND=saved)
        os.environ.pop("VSLIB_PROCESSES")
        if saved_processes is not None:
            os.environ["VSLIB_PROCESSES"] = saved_processes
    return {
        "root": root,
        "target": target,
        "before": before,
        "code": code,
        "out": stdout.getvalue(),
        "cwd_kept": os.getcwd() == cwd,
        "processes_after": processes_after,
    }


def test_failed_notebook_leaves_target_untouched(run):
    target = run["target"]
    after = tree(target)
    old = {name: data for name, data in after.items() if "b_fails" in name}
    assert old == run["before"], "the failing notebook changed its files in the target"
    assert not list(target.glob(".partial-*")), "a staging folder was left behind"


def test_failure_is_named_and_the_others_run(run):
    assert run["code"] == cli.EXIT_FAILED
    out = run["out"]
    assert "[1/2] a_ok.ipynb" in out and "[2/2] b_fails.ipynb" in out
    assert "1 of 2 notebooks failed" in out
    assert "b_fails.ipynb: RuntimeError" in out and "planted failure" in out
    failed_copy = run["root"] / "executed" / "failed" / "b_fails.ipynb"
    assert failed_copy.exists(), "the failed executed copy (with its traceback) is kept"
    assert "planted failure" in failed_copy.read_text()
    assert not (run["root"] / "executed" / "b_fails.ipynb").exists()


def test_finished_notebook_moves_its_files(run):
    target = run["target"]
    assert (target / "a_ok.png").stat().st_size > 0
    assert (target / "a_ok_run" / "arrays.txt").read_text() == "new"
    assert not (target / "summary.json").exists(), "summary.json goes to summaries/<stem>.json"
    summary = json.loads((target / "summaries" / "a_ok.json").read_text())
    assert summary["label"] == "from the command line"
    assert summary["count"] == 3  # -p values are YAML scalars
    manifest = (target / ".manifests" / "a_ok.txt").read_text().split()
    assert manifest == ["a_ok.png", "a_ok_run"]
    executed = (run["root"] / "executed" / "a_ok.ipynb").read_text()
    assert ".partial-" not in executed, "the executed copy names the staging folder"
    assert json.dumps(str(target.resolve()))[1:-1] in executed


def test_kernels_use_the_inline_backend(run):
    summary = json.loads((run["target"] / "summaries" / "a_ok.json").read_text())
    assert summary["backend"] == runner.INLINE_BACKEND
    assert summary["cwd"] == str(run["root"] / "notebooks"), "the kernel runs in notebooks/"
    assert run["cwd_kept"], "the runner changed the working directory of its process"
    executed = nbformat.read(run["root"] / "executed" / "a_ok.ipynb", as_version=4)
    images = [
        output
        for cell in executed.cells
        for output in cell.get("outputs", [])
        if "image/png" in output.get("data", {})
    ]
    assert len(images) == 1, "the figure of the notebook is shown inline"
    text = json.dumps(executed.cells)
    assert "without encryption" not in text and "pybullet build time" not in text


def _signals_sent_at_shutdown(manager_class):
    """Start a kernel with ``manager_class``, shut it down: the signals the manager sent."""
    sent = []

    class Recording(manager_class):
        async def _async_signal_kernel(self, signum):
            sent.append(signum)
            await super()._async_signal_kernel(signum)

    async def start_and_stop():
        manager = Recording(kernel_name="python3")
        await manager.start_kernel()
        client = manager.client()
        client.start_channels()
        await client.wait_for_ready(timeout=60)
        client.stop_channels()
        await manager.shutdown_kernel()

    asyncio.run(start_and_stop())
    return sent


def test_a_kernel_that_dies_is_named_and_leaves_no_copy(tmp_path):
    """The executed copy is written once, at the end (or by papermill for a cell that
    raised), so a kernel that dies leaves no copy: its record names the cause, and the
    target keeps what it had."""
    write_notebook(tmp_path / "dies.ipynb", ["import os\nos._exit(3)"], stem="dies")
    target, executed = tmp_path / "figures", tmp_path / "executed" / "dies.ipynb"
    populate_old_outputs(target)
    before = tree(target)
    older = executed.parent / "failed" / "dies.ipynb"  # an earlier run's traceback
    older.parent.mkdir(parents=True)
    older.write_text("an earlier failure")
    record = runner.run_notebook(tmp_path / "dies.ipynb", target, executed)
    assert record.error is not None and record.error.startswith("DeadKernelError")
    assert record.executed is None and not list(executed.parent.rglob("*.ipynb"))
    assert tree(target) == before


#: A child process that spends 1 s of CPU, waited for by the kernel (whose own start
#: costs about 0.3 s).
BUSY_CHILD = """
import subprocess, sys
burn = "import time\\nt = time.process_time()\\nwhile time.process_time() - t < 1.0: pass"
subprocess.run([sys.executable, "-c", burn], check=True)
"""


def test_the_record_counts_the_cpu_of_the_kernel_and_its_workers(tmp_path, monkeypatch):
    notebook = nbformat.v4.new_notebook(
        cells=[
            nbformat.v4.new_code_cell("output_dir = '.'", metadata={"tags": ["parameters"]}),
            nbformat.v4.new_code_cell(BUSY_CHILD),
            nbformat.v4.new_code_cell(
                "import os, pathlib\n(pathlib.Path(output_dir) / 'processes.txt')"
                ".write_text(os.environ['VSLIB_PROCESSES'])"
            ),
        ]
    )
    notebook.metadata["kernelspec"] = {
        "name": "python3",
        "display_name": "Python 3",
        "language": "python",
    }
    (tmp_path / "notebooks").mkdir()
    nbformat.write(notebook, tmp_path / "notebooks" / "busy.ipynb")
    stream = io.StringIO()
    monkeypatch.setenv("VSLIB_PROCESSES", "5")  # the caller's choice reaches the kernel
    (record,) = runner.run_notebooks(
        tmp_path / "notebooks",
        output_dir=tmp_path / "out",
        executed_dir=tmp_path / "executed",
        progress=False,
        stream=stream,
    )
    assert record.ok, record.error
    # the child's second, and the kernel's own start on top
    assert 1.0 < record.cpu_seconds < 1.0 + 30.0
    last = stream.getvalue().splitlines()[-1]
    assert re.fullmatch(
        rf"the notebook ran in [\d.]+ s \({record.cpu_seconds:.1f} CPU-s in the kernel\)", last
    )
    assert float(last.split()[4]) >= round(record.seconds, 1) - 0.1  # the whole run's wall time
    assert (tmp_path / "out" / "processes.txt").read_text() == "5"
    assert os.environ["VSLIB_PROCESSES"] == "5"


def test_two_kernels_at_a_time_share_the_cores(run):
    """With ``-j 2`` each kernel's pools get the cores over two (VSLIB_PROCESSES), the
    line says so, and the runner's process is left as it was."""
    summary = json.loads((run["target"] / "summaries" / "a_ok.json").read_text())
    share = max(1, available_cores() // 2)
    assert summary["processes"] == str(share)
    assert f"2 notebooks at a time; the worker pools of each: VSLIB_PROCESSES={share}" in run["out"]
    assert run["processes_after"] == ""


def test_the_command_line_names_each_notebooks_cpu_time(run):
    out = run["out"]
    assert re.search(r"a_ok\.ipynb done in [0-9.]+ s \([0-9.]+ CPU-s\)", out), out


def test_kernels_are_shut_down_without_an_interrupt():
    """jupyter_client interrupts a kernel (SIGINT) before it asks it to shut down, and a
    kernel that gets the signal while it handles a message writes "KeyboardInterrupt
    caught in kernel" to the terminal; the runner's kernel manager does not send it."""
    ours = runner.kernel_manager_class()
    assert signal.SIGINT in _signals_sent_at_shutdown(ours.__mro__[1])
    assert signal.SIGINT not in _signals_sent_at_shutdown(ours)
    assert runner._kernel_config().NotebookClient.kernel_manager_class is ours


def test_install_outputs_order_and_stale_files(tmp_path):
    target, staging = tmp_path / "figures", tmp_path / "figures" / ".partial-nb-1-x"
    staging.mkdir(parents=True)
    (staging / "kept.png").write_text("new")
    (staging / "summary.json").write_text("{}")
    (target / "kept.png").write_text("old")
    (target / "dropped.png").write_text("old, no longer written")
    (target / "other.png").write_text("another notebook's")
    (target / ".manifests").mkdir()
    (target / ".manifests" / "nb.txt").write_text("kept.png\ndropped.png\n")
    (target / ".manifests" / "other.txt").write_text("other.png\n")
    assert runner.install_outputs(staging, target, "nb") == ["kept.png"]
    assert (target / "kept.png").read_text() == "new"
    assert not (target / "dropped.png").exists()
    assert (target / "other.png").exists()
    assert (target / "summaries" / "nb.json").read_text() == "{}"
    assert list(staging.iterdir()) == []


def test_killed_run_leaves_no_partial_file(tmp_path):
    """SIGKILL mid-notebook: nothing reaches the target; the next run clears the staging."""
    notebooks = tmp_path / "notebooks"
    notebooks.mkdir()
    write_notebook(notebooks / "slow.ipynb", ["import time; time.sleep(60)"], stem="slow")
    target = tmp_path / "out"
    command = [sys.executable, "-m", "vslib", "notebooks", "--notebook-dir", str(notebooks)]
    command += ["--output-dir", str(target), "--executed-dir", str(tmp_path / "x")]
    process = subprocess.Popen(
        command, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        # the summary is the last file the notebook writes before it sleeps: the kernel runs
        # in a session of its own (jupyter_client), so it outlives the kill below, and one
        # still writing would race the clean-up at the end of this test
        deadline = time.monotonic() + 60
        while not list(target.glob(".partial-slow-*/summary.json")):
            assert process.poll() is None, "the runner ended before the notebook wrote"
            assert time.monotonic() < deadline, "the notebook never wrote its summary"
            time.sleep(0.2)
    finally:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait()
    assert not (target / "slow.png").exists() and not (target / "summaries").exists()
    runner._remove_stale_partials(target, "slow")
    assert not list(target.glob(".partial-*"))


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("mode=sampled", ("mode", "sampled")),
        ("duration=2", ("duration", 2)),
        ("duration=1.0e+1", ("duration", 10.0)),
        ("full=true", ("full", True)),
        ("duration=null", ("duration", None)),
        ("label='01'", ("label", "01")),
        ("label=a=b", ("label", "a=b")),
    ],
)
def test_parse_parameter(text, expected):
    assert runner.parse_parameter(text) == expected


@pytest.mark.parametrize("text", ["mode", "=1", "1x=2", "seeds=[1, 2]", "m={a: 1}", "x=[1"])
def test_parse_parameter_refuses(text):
    with pytest.raises(runner.RunnerError, match="-p"):
        runner.parse_parameter(text)


def test_parameters_route_to_their_own_folder():
    path = Path("notebooks/01_one_point.ipynb")
    assert runner.plan_outputs(path) == (
        Path("figures"),
        Path("build/notebooks/01_one_point.ipynb"),
    )
    target, executed = runner.plan_outputs(path, parameters={"mode": "sampled", "seed": 3})
    assert target == Path("build/runs/01_one_point-mode-sampled_seed-3")
    assert executed == target / "01_one_point.ipynb"
    target, _ = runner.plan_outputs(path, ci=True)
    assert target == Path("build/runs/01_one_point-ci")
    assert len(runner.parameter_slug({"config": "../data/" + "x" * 200 + ".yaml"})) <= 60


def test_bad_input_exits_2(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["notebooks"]) == cli.EXIT_BAD_INPUT
    assert "notebook folder 'notebooks' does not exist" in capsys.readouterr().err
    (tmp_path / "notebooks").mkdir()
    write_notebook(tmp_path / "notebooks" / "01_a.ipynb", [], stem="a")
    write_notebook(tmp_path / "notebooks" / "02_b.ipynb", [], stem="b")
    assert cli.main(["notebooks", "03"]) == cli.EXIT_BAD_INPUT
    assert "'03' is not a notebook" in capsys.readouterr().err
    assert cli.main(["notebooks", "0"]) == cli.EXIT_BAD_INPUT
    assert "'0' is ambiguous" in capsys.readouterr().err
    assert cli.main(["notebooks", "-p", "mod=1"]) == cli.EXIT_BAD_INPUT
    assert "no parameter 'mod'" in capsys.readouterr().err
    assert cli.main(["notebooks", "--ci"]) == cli.EXIT_BAD_INPUT
    assert "ci.yaml" in capsys.readouterr().err
    # an output folder that cannot be made, refused before any kernel starts
    (tmp_path / "a_file").write_text("mine", encoding="utf-8")
    for folder in ("a_file", "a_file/sub"):
        assert cli.main(["notebooks", "01", "--output-dir", folder]) == cli.EXIT_BAD_INPUT
        out, err = capsys.readouterr()
        assert "--output-dir:" in err and "a_file is a file, not a folder" in err
        assert "[1/1]" not in out  # nothing started
    (tmp_path / "figures").write_text("mine", encoding="utf-8")  # where the default goes
    assert cli.main(["notebooks", "01"]) == cli.EXIT_BAD_INPUT
    out, err = capsys.readouterr()
    assert "01_a's output folder:" in err and "figures is a file, not a folder" in err
    assert "[1/1]" not in out
    (tmp_path / "figures").unlink()
    assert cli.main(["notebooks", "--notebook-dir", "a_file"]) == cli.EXIT_BAD_INPUT
    assert "'a_file' is a file, not a folder" in capsys.readouterr().err
    monkeypatch.setenv("VSLIB_PROCESSES", "0")  # refused before any kernel starts
    assert cli.main(["notebooks"]) == cli.EXIT_BAD_INPUT
    assert "VSLIB_PROCESSES: must be a positive integer" in capsys.readouterr().err


@pytest.mark.parametrize("before", [None, "", " ", "3"])
def test_kernel_environment_fills_what_is_unset_and_leaves_this_process_alone(monkeypatch, before):
    """Unset, empty or blank values get the default, a value the caller set stays, the
    backend is always the inline one, and this process's environment is not touched."""
    names = ("VSLIB_PROCESSES", "VSLIB_FIGURE_FORMATS", *runner.KERNEL_THREAD_VARIABLES)
    for name in names:
        if before is None:
            monkeypatch.delenv(name, raising=False)
        else:
            monkeypatch.setenv(name, before)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("VSLIB_TEST_OTHER", "kept")
    snapshot = dict(os.environ)
    defaults = {"VSLIB_PROCESSES": "1", "VSLIB_FIGURE_FORMATS": "png"}
    environment = runner.kernel_environment(defaults)
    assert dict(os.environ) == snapshot
    expected = {**dict.fromkeys(runner.KERNEL_THREAD_VARIABLES, "1"), **defaults}
    if before == "3":
        expected = dict.fromkeys(expected, "3")
    assert {name: environment[name] for name in names} == expected
    assert environment["MPLBACKEND"] == runner.INLINE_BACKEND
    assert environment["VSLIB_TEST_OTHER"] == "kept"
    # another mapping than this process's
    assert runner.kernel_environment(environ={})["OMP_NUM_THREADS"] == "1"


def test_running_notebooks_leaves_this_process_environment_alone(tmp_path, monkeypatch):
    """The mapping goes to the kernel manager (its ``kernel_env``); papermill, and what it
    starts in this process, see this process's environment unchanged, during and after."""
    import papermill

    monkeypatch.setenv("MPLBACKEND", "Agg")
    for name in ("VSLIB_PROCESSES", "VSLIB_FIGURE_FORMATS", *runner.KERNEL_THREAD_VARIABLES):
        monkeypatch.delenv(name, raising=False)
    (tmp_path / "notebooks").mkdir()
    write_notebook(tmp_path / "notebooks" / "a.ipynb", [], stem="a")
    (tmp_path / "ci.yaml").write_text("a: {}\n")
    before = dict(os.environ)
    seen = []

    def fake_execute(*args, config=None, **kwargs):
        seen.append((dict(os.environ), config.NotebookClient.kernel_manager_class.kernel_env))
        raise RuntimeError("stand-in for a kernel")

    monkeypatch.setattr(papermill, "execute_notebook", fake_execute)
    options = {"ci": True, "ci_file": tmp_path / "ci.yaml", "output_dir": tmp_path / "out"}
    (record,) = runner.run_notebooks(tmp_path / "notebooks", stream=io.StringIO(), **options)
    assert "stand-in for a kernel" in record.error
    ((during, kernel_env),) = seen
    assert during == before and dict(os.environ) == before
    assert kernel_env["MPLBACKEND"] == runner.INLINE_BACKEND
    assert kernel_env["VSLIB_FIGURE_FORMATS"] == "png" and kernel_env["OMP_NUM_THREADS"] == "1"


def test_the_manager_starts_the_kernel_with_its_mapping_unless_given_one(monkeypatch):
    from jupyter_client.manager import AsyncKernelManager

    calls = []

    async def fake_start(self, **kw):
        calls.append(kw.get("env"))

    monkeypatch.setattr(AsyncKernelManager, "start_kernel", fake_start)
    config = runner._kernel_config(environment={"A": "1"})
    manager = config.NotebookClient.kernel_manager_class()
    asyncio.run(manager.start_kernel())
    asyncio.run(manager.start_kernel(env={"B": "2"}))
    assert calls == [{"A": "1"}, {"B": "2"}]


def test_the_printed_share_is_the_kernels_whatever_the_cores(tmp_path, monkeypatch):
    """With four cores and two notebooks at a time, the line names the kernels' share, 2,
    not this process's default, 4 (so the check does not hold only on two cores)."""
    monkeypatch.delenv("VSLIB_PROCESSES", raising=False)
    monkeypatch.setattr(runner, "available_cores", lambda: 4)
    monkeypatch.setattr("vslib.processes.available_cores", lambda: 4)
    (tmp_path / "notebooks").mkdir()
    for stem in ("a", "b"):
        write_notebook(tmp_path / "notebooks" / f"{stem}.ipynb", [], stem=stem)
    seen = []

    def fake_run(path, target, executed, parameters, progress=False, environment=None):
        seen.append(environment["VSLIB_PROCESSES"])
        return runner.NotebookRun(name=path.name, target=target, seconds=0.0)

    monkeypatch.setattr(runner, "run_notebook", fake_run)
    stream = io.StringIO()
    runner.run_notebooks(tmp_path / "notebooks", jobs=2, output_dir=tmp_path, stream=stream)
    assert seen == ["2", "2"]
    assert "the worker pools of each: VSLIB_PROCESSES=2" in stream.getvalue()


def test_one_notebook_with_two_slots_gets_every_core(tmp_path, monkeypatch):
    """The share is over the notebooks that run at once: ``-j 2`` with one notebook gives
    its kernel all the cores (here through a stand-in for the kernel run)."""
    monkeypatch.delenv("VSLIB_PROCESSES", raising=False)
    (tmp_path / "notebooks").mkdir()
    write_notebook(tmp_path / "notebooks" / "a.ipynb", [], stem="a")
    seen = []

    def fake_run(path, target, executed, parameters, progress=False, environment=None):
        assert "VSLIB_PROCESSES" not in os.environ, "the runner changed its own environment"
        seen.append(environment.get("VSLIB_PROCESSES"))
        return runner.NotebookRun(name=path.name, target=target, seconds=0.0)

    monkeypatch.setattr(runner, "run_notebook", fake_run)
    stream = io.StringIO()
    runner.run_notebooks(tmp_path / "notebooks", jobs=2, output_dir=tmp_path, stream=stream)
    assert seen == [str(runner.kernel_processes(1))]
    assert "notebooks at a time" not in stream.getvalue()
    assert "VSLIB_PROCESSES" not in os.environ


def test_ci_runs_write_png_only_unless_the_caller_chose(tmp_path, monkeypatch):
    """``ci`` puts ``VSLIB_FIGURE_FORMATS=png`` in the kernels' environment, unless set."""
    monkeypatch.delenv("VSLIB_FIGURE_FORMATS", raising=False)
    (tmp_path / "notebooks").mkdir()
    write_notebook(tmp_path / "notebooks" / "a.ipynb", [], stem="a")
    (tmp_path / "ci.yaml").write_text("a: {}\n")
    seen = []

    def fake_run(path, target, executed, parameters, progress=False, environment=None):
        seen.append(environment.get("VSLIB_FIGURE_FORMATS"))
        return runner.NotebookRun(name=path.name, target=target, seconds=0.0)

    monkeypatch.setattr(runner, "run_notebook", fake_run)
    options = {"ci": True, "ci_file": tmp_path / "ci.yaml", "output_dir": tmp_path}
    runner.run_notebooks(tmp_path / "notebooks", stream=io.StringIO(), **options)
    monkeypatch.setenv("VSLIB_FIGURE_FORMATS", "pdf,png")
    runner.run_notebooks(tmp_path / "notebooks", stream=io.StringIO(), **options)
    assert seen == ["png", "pdf,png"]


def test_missing_extra_names_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "papermill", None)
    with pytest.raises(runner.RunnerError, match=r"'notebooks' extra"):
        runner._require_extra()


def test_the_last_line_counts_the_notebooks_and_gives_the_wall_time():
    """Two notebooks at a time: the wall time, not the sum of the notebooks' times (11 s
    here); "the notebook" for one, not "all 1 notebooks"."""
    a = runner.NotebookRun("a", seconds=5.0, cpu_seconds=4.0)
    b = runner.NotebookRun("b", seconds=6.0, cpu_seconds=5.0)
    line = runner._outcome_line([a, b], 7.04)
    assert line == "all 2 notebooks ran in 7.0 s (9.0 CPU-s in the kernels)"
    assert runner._outcome_line([a], 5.0) == "the notebook ran in 5.0 s (4.0 CPU-s in the kernel)"
    unread = runner.NotebookRun("c", seconds=1.0)
    assert runner._outcome_line([a, unread], 6.0) == "all 2 notebooks ran in 6.0 s"
    failed = runner.NotebookRun("d", seconds=1.0, error="RuntimeError: x")
    assert runner._outcome_line([failed], 1.0) == "1 of 1 notebook failed (1.0 s):"
    assert runner._outcome_line([a, failed], 6.0) == "1 of 2 notebooks failed (6.0 s):"


def test_an_interrupt_with_two_slots_starts_no_queued_notebook(tmp_path, monkeypatch):
    """Ctrl-C during ``-j 2``: the notebooks still queued never start (before, every one
    of them ran, each in a fresh kernel, before the command stopped)."""
    (tmp_path / "notebooks").mkdir()
    stems = [f"n{i}" for i in range(6)]
    for stem in stems:
        write_notebook(tmp_path / "notebooks" / f"{stem}.ipynb", [], stem=stem)
    started = []

    def fake_run(path, target, executed, parameters, progress=False, environment=None):
        started.append(path.stem)
        if path.stem == "n0":
            raise KeyboardInterrupt
        time.sleep(0.2)
        return runner.NotebookRun(name=path.name, target=target, seconds=0.2)

    monkeypatch.setattr(runner, "run_notebook", fake_run)
    with pytest.raises(KeyboardInterrupt):
        runner.run_notebooks(
            tmp_path / "notebooks", jobs=2, output_dir=tmp_path, stream=io.StringIO()
        )
    time.sleep(0.5)  # a queued notebook would have started by now
    assert "n0" in started and len(started) <= 3, started  # two slots, one refilled at most
