"""vslib: adaptive, uncalibrated, eye-in-hand image-based visual servoing.

A reference implementation of H. Wang, Y.-H. Liu and D. Zhou, "Adaptive Visual Servoing
Using Point and Line Features With an Uncalibrated Eye-in-Hand Camera", IEEE Trans.
Robotics 24(4), 2008. Flat modules named by topic:

``robots``      kinematics and dynamics (PaperArm), Sec. III.A, V
``camera``      the pinhole camera, Eqs. (1)-(6)
``points``      point parameterization, interaction matrix, regressors, Eqs. (7)-(14), (40)-(43)
``estimation``  stored frames, frame policies, the adaptive law, Eq. (46)
``control``     the controller, Eqs. (38), (61)
``lyapunov``    V and its derivative, Eqs. (48)-(54)
``simulate``    continuous and sampled closed-loop simulation
``checks``      ranks, Lyapunov checks, summaries, hold stability
``figures``     the paper's figures from simulation arrays
``config``      experiment files; ``experiments`` builds systems from them
"""

__version__ = "0.1.0"
