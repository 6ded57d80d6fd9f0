"""vslib: adaptive, uncalibrated, eye-in-hand image-based visual servoing.

A reference implementation of H. Wang, Y.-H. Liu and D. Zhou, "Adaptive Visual Servoing
Using Point and Line Features With an Uncalibrated Eye-in-Hand Camera", IEEE Trans.
Robotics 24(4), 2008. Flat modules named by topic:

``robots``          kinematics and dynamics (PaperArm, Puma560), Sec. III.A, V
``urdf``            URDF of a DH arm from its link data
``camera``          the pinhole camera and image lines, Eqs. (1)-(6), (16)-(20)
``points``          points: parameterization, A, a, regressors, Eqs. (7)-(14), (40)-(43)
``lines``           lines: b, L, c, regressors, the line controller, Eqs. (16)-(35), (62)-(78)
``estimation``      stored frames, frame policies, the adaptive law, Eqs. (46), (66)
``control``         the point controller, Eqs. (38), (61)
``lyapunov``        V and its derivative, Eqs. (48)-(54), (68)-(73)
``simulate``        continuous and sampled closed-loop simulation (exact plant)
``plant_pybullet``  pybullet plant with a rendered eye-in-hand camera
``vision``          feature measurement from rendered images
``checks``          ranks, Lyapunov checks, summaries, hold stability
``figures``         the paper's figures from simulation arrays
``gains``, ``errors``, ``config``; ``experiments`` builds systems from experiment files
"""

__version__ = "0.1.0"
