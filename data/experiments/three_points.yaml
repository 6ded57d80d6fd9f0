# Experiment B of the paper (Sec. V.B): regulation of three image points with the 3-DOF arm.
# Each value says where it comes from: "paper" (Sec. V.B of Wang, Liu, Zhou, T-RO 2008),
# "experiment A" (values the paper gives in Sec. V.A and that the issue carries over), or
# "our choice" (the paper does not give it). Read by vslib.config.load_config.
#
# n = 3 joints < 2 S = 6 image coordinates: outside the convergence claim of Sec. III.E
# (n >= 2 S, or n = 6 and S >= 3); the desired image is reachable (it is the projection
# at joints.desired), but the arm may stop in another configuration.

experiment: three_points
description: >-
  Three points, uncalibrated eye-in-hand camera, 3-DOF arm (paper Sec. V.B, Figs. 9-10).
robot: paper_arm                 # paper Sec. V: the 3-DOF arm (model in vslib/robots.py)

camera:
  true:
    # paper Sec. V: true intrinsics in pixels (no skew).
    intrinsics: {au: 2182.0, av: 2186.0, u0: 340.0, v0: 199.0}
    width: 640                   # our choice (not given; consistent with u0 = 340, v0 = 199)
    height: 480                  # our choice
    # Our choice: the camera pose in the end-effector frame. The columns of the rotation
    # are the camera axes in end-effector coordinates: camera x = EE z, camera y = -EE y,
    # optical axis camera z = EE x, i.e. the camera looks along link 3.
    T_ec:
      rotation:
        - [0.0, 0.0, 1.0]
        - [0.0, -1.0, 0.0]
        - [1.0, 0.0, 0.0]
      # 3 cm behind the tip and 2 cm to its side (+EE z): the EE origin is 3 cm in front of
      # the camera, so M34 = pz = 0.03 > 0, the sign of the paper's fixed estimate M34_hat = +1 (Eq. (9)).
      translation: [-0.03, 0.0, 0.02]
  initial_estimate:
    # paper Sec. V.A/V.B (experiment A's values): initial intrinsics au = av = 2000, u0 = v0 = 300.
    intrinsics: {au: 2000.0, av: 2000.0, u0: 300.0, v0: 300.0}
    # paper Sec. V.A (the issue: T_hat of experiment A): the initial T_hat, read as the end-effector frame seen from the
    # camera (T_ec^-1), so that M_hat = K_hat T_hat[:3, :] has M_hat34 = 1. Its 3x3 block
    # is only approximately a rotation (0.3^2 + 0.95^2 = 0.9925, defect 0.0075): accepted
    # up to ESTIMATE_ROTATION_TOL = 0.05 and reported as rotation_defect.
    T_ce:
      - [-0.3, 0.0, 0.95, 0.0]
      - [0.0, -1.0, 0.0, 0.0]
      - [0.95, 0.0, 0.3, 1.0]
      - [0.0, 0.0, 0.0, 1.0]

features:
  points:
    # Our choice: a small non-collinear triangle, 3-4 cm around experiment A's point
    # (0.726, -0.018, 0.162), in the plane x = 0.726 m that faces the camera at the
    # desired joints; base-frame coordinates, metres.
    true:
      - [0.726, 0.012, 0.182]
      - [0.726, -0.048, 0.172]
      - [0.726, -0.018, 0.132]
    initial_estimate:            # paper Sec. V.B: x1_hat, x2_hat, x3_hat, metres
      - [1.0, -0.1, 0.2]
      - [1.0, -0.15, 0.25]
      - [1.0, -0.15, 0.15]

joints:                          # our choice (the paper gives no joint angles), rad
  initial: [0.05, 0.46, -0.42]   # experiment A's start: the points start 150-180 px away
  desired: [0.0, 0.5, -0.5]      # the desired image points are the projections here
  initial_velocity: [0.0, 0.0, 0.0]   # our choice: start at rest

gains:                           # paper Sec. V.B (unitless there); scalars mean gain * I
  K1: 35                         # joint damping, 3 x 3
  B: 5.0e-6                      # image-error gain, 2 x 2 per point
  K3: 0.001                      # frame-error gain, 2 x 2 per point
  Gamma: 10000                   # estimator gain, 92 x 92 (27 * 3 + 11 parameters, our layout)

sampled:                         # our choice, for the sampled (zero-order-hold) mode only
  gain_scale: 5.0e-4             # all four gains multiplied by this (see notebook 02)
  substeps: 4                    # integration substeps per sampling period
  duration: 8.0                  # our choice, seconds

# Our choice: the paper gives no sampling period for experiment B; we keep experiment A's
# 15 ms.
sampling_period: 0.015
duration: 5.0                    # our choice, seconds

frames:
  k: 7                           # paper Sec. V.B: 7 stored frames
  policy: time                   # our choice: the paper does not say how frames are picked
  spacing: 0.05                  # our choice: one frame every 0.05 s (time policy)
  threshold: 0.01                # our choice: joint motion (rad) for the motion policy
  when_full: keep                # our choice: keep the first k frames

image_margin: 0.0                # our choice: px kept clear of the image border
