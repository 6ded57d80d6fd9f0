"""Times the pre-redesign code for ``bench_control_step.py``, in its own process.

``python baseline_worker.py ROOT``: imports ``vslib`` from the checkout ``ROOT`` (the tree
before the engine redesign, e.g. the worktree ``/tmp/wt``) and answers one JSON request a
line on stdin with one JSON line on stdout:

``{"op": "step", "check": bool, "number": int}`` -> CPU seconds per control step and its
outputs; ``{"op": "simulate", "mode": str, "duration": float, "gain_scale": float}`` ->
CPU seconds of the whole ``simulate()``; ``{"op": "quit"}``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main():
    root = Path(sys.argv[1]).resolve()
    sys.path.insert(0, str(root))
    # imported from ROOT, once the path is set
    from bench_common import cpu_per_call, cpu_simulate, step_case  # noqa: PLC0415

    import vslib  # noqa: PLC0415

    config = root / "data" / "experiments" / "one_point.yaml"
    system, ctrl, arguments = step_case(config)
    print(json.dumps({"vslib": str(Path(vslib.__file__).parent)}), flush=True)
    for line in sys.stdin:
        request = json.loads(line)
        if request["op"] == "quit":
            break
        if request["op"] == "step":
            check = request["check"]
            seconds = cpu_per_call(
                lambda check=check: ctrl.step(*arguments, check=check), request["number"]
            )
            tau, rate, depth = ctrl.step(*arguments, check=check)
            answer = {"seconds": seconds, "out": [tau.tolist(), rate.tolist(), depth.tolist()]}
        else:
            scale = request["gain_scale"]
            run_system = system.with_gains(scale) if scale != 1.0 else system
            seconds, result = cpu_simulate(run_system, request["mode"], request["duration"])
            answer = {"seconds": seconds, "status": result.status, "samples": int(result.t.size)}
        print(json.dumps(answer), flush=True)


if __name__ == "__main__":
    main()
