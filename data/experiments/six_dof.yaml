# The 6-DOF case of Sec. III.E (n = 6, S >= 3): the PUMA 560 servoing four points with
# the unknowns of the paper's experiments (intrinsics, camera mount, point positions).
# The paper has no such experiment: every value is "experiment B" (gains), "experiment A"
# (intrinsics and their initial estimate) or "our choice". Read by vslib.config.load_config.

experiment: six_dof
description: >-
  Four points, uncalibrated eye-in-hand camera on the flange of a PUMA 560 (Sec. III.E).
robot: puma560                   # vslib.robots.Puma560 (Corke's toolbox, Armstrong et al.)

camera:
  true:
    # experiment A (paper Sec. V): true intrinsics in pixels (no skew).
    intrinsics: {au: 2182.0, av: 2186.0, u0: 340.0, v0: 199.0}
    width: 640                   # our choice, as in experiment A
    height: 480                  # our choice
    # Our choice: the camera looks along the flange's z axis (camera axes = flange axes),
    # 5 cm to the side (flange y) and 2 cm behind the flange plane, so the flange origin
    # is 2 cm in front of the camera: M34 = pz = 0.02 > 0 (fixed estimate +1, Eq. (9)).
    T_ec:
      rotation:
        - [1.0, 0.0, 0.0]
        - [0.0, 1.0, 0.0]
        - [0.0, 0.0, 1.0]
      translation: [0.0, 0.05, -0.02]
  initial_estimate:
    # experiment A (paper Sec. V.A): initial intrinsics au = av = 2000, u0 = v0 = 300.
    intrinsics: {au: 2000.0, av: 2000.0, u0: 300.0, v0: 300.0}
    # Our choice: T_ec^-1 turned by about 0.11 rad (rotation vector (0.08, -0.06, 0.05))
    # and shifted by (1, -1.5, 1) cm, rounded to 3 decimals (rotation defect about 1e-3).
    T_ce:
      - [0.997, -0.052, -0.058, 0.01]
      - [0.047, 0.996, -0.081, -0.065]
      - [0.062, 0.078, 0.995, 0.03]
      - [0.0, 0.0, 0.0, 1.0]

features:
  points:
    # Our choice: a 5 cm square (one corner 2 cm deeper, so not coplanar) about 0.45 m
    # in front of the camera at the desired joints; base-frame coordinates, metres.
    true:
      - [1.026, -0.075, 0.633]
      - [1.026, -0.075, 0.683]
      - [1.026, -0.125, 0.683]
      - [1.046, -0.125, 0.633]
    initial_estimate:            # our choice: guesses 5-10 cm off, metres
      - [1.1, -0.05, 0.6]
      - [1.1, -0.05, 0.7]
      - [1.1, -0.15, 0.7]
      - [1.1, -0.15, 0.6]

joints:                          # our choice, rad
  initial: [0.03, 0.805398, 3.111593, 0.06, 0.745398, 0.12]  # qn + (0.03, 0.02, -0.03, 0.06, -0.04, 0.12)
  desired: [0.0, 0.785398, 3.141593, 0.0, 0.785398, 0.0]     # qn of Corke's toolbox (rounded)
  initial_velocity: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

gains:                           # experiment B's values (paper Sec. V.B); scalars mean gain * I
  K1: 35                         # joint damping, 6 x 6
  B: 5.0e-6                      # image-error gain, 2 x 2 per point
  K3: 0.001                      # frame-error gain, 2 x 2 per point
  Gamma: 10000                   # estimator gain, 119 x 119 (27 * 4 + 11 parameters)

sampled:                         # our choice, for the sampled (zero-order-hold) mode only
  gain_scale: 1.0e-4             # all four gains multiplied by this (see notebook 04)
  substeps: 4
  duration: 8.0

sampling_period: 0.015           # our choice: experiment A's 15 ms
duration: 8.0                    # our choice, seconds

frames:
  k: 20                          # our choice: 20 frames x 8 equations > 119 unknowns
  policy: time                   # our choice
  spacing: 0.05                  # our choice: one frame every 0.05 s
  threshold: 0.01                # our choice: joint motion (rad) for the motion policy
  when_full: keep                # our choice

image_margin: 0.0                # our choice

# Only the pybullet camera plant reads this section; its defaults are per joint of the
# 3-DOF arm, so a 6-joint robot must give its own. Gear ratios |G| of Corke's toolbox
# (Puma560.py); the encoders and the torque limits are not modelled here (disabled; the
# motor powers are placeholders that nothing reads while disabled).
sensing:
  features: model
  gear_ratios: [[62.6111, 1.0], [107.815, 1.0], [53.7063, 1.0], [76.0364, 1.0], [71.923, 1.0], [76.686, 1.0]]
  encoder: {enabled: false}
  torque_limits:
    enabled: false
    motor_power_W: [100.0, 100.0, 100.0, 50.0, 50.0, 50.0]
