"""vslib: adaptive, uncalibrated, eye-in-hand image-based visual servoing.

A reference implementation of H. Wang, Y.-H. Liu and D. Zhou, "Adaptive Visual Servoing
Using Point and Line Features With an Uncalibrated Eye-in-Hand Camera", IEEE Trans.
Robotics 24(4), 2008. The equations, with the paper's numbering and its errors, are in
``docs/equations.md``.

The top level holds what a user needs to run an experiment:

>>> import vslib
>>> system = vslib.build_system("data/experiments/one_point.yaml")  # doctest: +SKIP
>>> result = vslib.simulate(system)                                  # doctest: +SKIP
>>> vslib.summarize(system, result)["status"]                        # doctest: +SKIP
'converged'

Modules, bottom to top (imports run one way; ``tests/test_layers.py`` checks it):

``errors``, ``linalg``, ``ode``    exceptions, small linear algebra, the implicit solver
``processes``            worker processes and their default count (VSLIB_PROCESSES)
``gains``, ``protocols``  gains; the interfaces (typing.Protocol)
``urdf``, ``robots``     kinematics and dynamics (PaperArm, Puma560), Sec. III.A, V
``kernels``              the compiled kernels of the fast extra (numba), optional
``camera``               the pinhole camera, Eqs. (1)-(6), (16)-(20)
``imagelines``           image-line geometry: the sign rule, chords, line errors
``points``               point features: A, a, regressors, Eqs. (7)-(14), (40)-(43)
``lines``                line features: b, L, c, regressors, Eqs. (16)-(35), (64)-(65)
``estimation``           stored frames, frame policies, the adaptive laws, Eqs. (46), (66)
``control``              the point and line controllers, Eqs. (38), (61), (62)
``excitation``           null-space excitation of the estimate (ours: (E3))
``systems``              servo systems: everything one closed-loop run needs
``lyapunov``             V and its derivative, Eqs. (48)-(54), (68)-(73)
``simulate``             continuous and sampled simulation (exact plant), statuses
``batched``              many sampled runs at once, in arrays (the sweeps' engine)
``vision``               feature measurement from rendered images
``plant_pybullet``       pybullet plant with a rendered eye-in-hand camera
``checks``               ranks, Lyapunov checks, summaries, hold stability
``identification``       identifiability measures of an estimate (notebook 08)
``figures``, ``diagrams``, ``animations``  the figures, setup drawings, animations
``config``, ``experiments``  typed experiment files; systems built from them
``multirate``            timing: the hybrid loop, noise and latency (notebook 06)
``baselines``            the peer controllers and their studies (notebook 06)
``outputs``              run outputs written atomically (``vslib run``)
``sweeps``               Monte-Carlo sweeps on Dask (notebook 07, ``vslib sweep``)
``runner``, ``cli``      the notebook runner and the ``vslib`` command
"""

from .camera import Camera
from .checks import summarize
from .config import load_config
from .errors import ConfigError, VslibError
from .experiments import build_line_system, build_point_system, build_system
from .lines import LineFeature
from .plant_pybullet import simulate_pybullet
from .points import PointFeature
from .robots import PaperArm, Puma560
from .simulate import STATUSES, SimulationResult, simulate

__version__ = "0.1.0"

__all__ = [
    "load_config",
    "build_system",
    "build_point_system",
    "build_line_system",
    "simulate",
    "simulate_pybullet",
    "summarize",
    "SimulationResult",
    "STATUSES",
    "PaperArm",
    "Puma560",
    "Camera",
    "PointFeature",
    "LineFeature",
    "VslibError",
    "ConfigError",
]
