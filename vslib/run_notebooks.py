"""Execute the notebooks with papermill: ``python -m vslib.run_notebooks --all``.

Each notebook runs with its full-size defaults (the values of its ``parameters`` cell),
except ``output_dir``, which is ``figures/<notebook stem>/`` (its figures, PDF and PNG,
its ``summary.json`` and its run's arrays). Executed copies go to ``build/notebooks/``
(ignored by git). ``make figures`` calls this.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"


def notebook_paths(names=None):
    """The notebooks to run: all of ``notebooks/*.ipynb`` or those whose stem is in ``names``."""
    paths = sorted(NOTEBOOKS.glob("*.ipynb"))
    if names:
        known = {path.stem: path for path in paths}
        missing = [name for name in names if name not in known]
        if missing:
            raise SystemExit(f"unknown notebooks {missing} (known: {sorted(known)})")
        paths = [known[name] for name in names]
    return paths


def run(path, output_dir, build_dir, parameters=None):
    """Execute one notebook; return its wall time in seconds."""
    import papermill

    build_dir.mkdir(parents=True, exist_ok=True)
    params = {"output_dir": str(output_dir)}
    params.update(parameters or {})
    start = time.perf_counter()
    papermill.execute_notebook(
        str(path),
        str(build_dir / path.name),
        parameters=params,
        kernel_name="python3",
        cwd=str(path.parent),
        progress_bar=False,
    )
    return time.perf_counter() - start


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="notebook stems, e.g. 01_one_point")
    parser.add_argument("--all", action="store_true", help="run every notebook")
    parser.add_argument(
        "--output-dir", default=str(ROOT / "figures"), help="each notebook writes to a subfolder"
    )
    parser.add_argument("--build-dir", default=str(ROOT / "build" / "notebooks"))
    parser.add_argument(
        "--ci", action="store_true", help="use the small parameters of data/ci.yaml"
    )
    args = parser.parse_args(argv)
    if not args.all and not args.names:
        parser.error("name notebooks or pass --all")
    ci = yaml.safe_load((ROOT / "data" / "ci.yaml").read_text()) if args.ci else {}
    output_dir = Path(args.output_dir).resolve()
    output_dir.mkdir(parents=True, exist_ok=True)
    for path in notebook_paths(None if args.all else args.names):
        parameters = {k: v for k, v in (ci.get(path.stem) or {}).items() if k != "expected_status"}
        seconds = run(path, output_dir, Path(args.build_dir), parameters)
        summary = output_dir / "summary.json"
        if summary.exists():
            (output_dir / "summaries").mkdir(exist_ok=True)
            summary.replace(output_dir / "summaries" / f"{path.stem}.json")
        print(f"{path.name}: {seconds:.1f} s -> {output_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
