# Experiment A of the paper (Sec. V.A): regulation of one image point with the 3-DOF arm.
# Each value says where it comes from: "paper" (Sec. V.A of Wang, Liu, Zhou, T-RO 2008)
# or "our choice" (the paper does not give it). Read by vslib.config.load_config, which
# refuses unknown keys and fills the defaults listed in its module docstring.

experiment: one_point
description: >-
  One point, uncalibrated eye-in-hand camera, 3-DOF arm (paper Sec. V.A, Figs. 5-8).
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
      # 3 cm behind the tip (along -EE x, the optical axis) and 2 cm to its side (along
      # +EE z, which stays horizontal on this arm; it is the camera x axis): the EE origin
      # is 3 cm in front of the camera, so M34 = pz = 0.03 > 0, the sign of the paper's
      # fixed estimate M34_hat = +1 (Eq. (9)).
      translation: [-0.03, 0.0, 0.02]
  initial_estimate:
    # paper Sec. V.A: initial intrinsics au = av = 2000, u0 = v0 = 300.
    intrinsics: {au: 2000.0, av: 2000.0, u0: 300.0, v0: 300.0}
    # paper Sec. V.A: the initial T_hat, read as the end-effector frame seen from the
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
    true:                        # our choice: base-frame coordinates, metres
      - [0.726, -0.018, 0.162]
    initial_estimate:            # paper Sec. V.A: x_hat = [1, -0.1, 0.2] m
      - [1.0, -0.1, 0.2]

joints:                          # our choice (the paper gives no joint angles), rad
  initial: [0.05, 0.46, -0.42]   # the image point starts about 180 px from its goal
  desired: [0.0, 0.5, -0.5]      # the desired image point is the projection here
  initial_velocity: [0.0, 0.0, 0.0]   # our choice: start at rest

gains:                           # paper Sec. V.A (unitless there); scalars mean gain * I
  K1: 40                         # joint damping, 3 x 3
  B: 1.0e-5                      # image-error gain, 2 x 2 (write 1.0e-5: YAML reads 1e-5 as text)
  K3: 0.001                      # frame-error gain, 2 x 2
  Gamma: 5000                    # estimator gain, 38 x 38 (27 * 1 + 11 parameters)

sampled:                         # our choice, for the sampled (zero-order-hold) mode only
  gain_scale: 5.0e-4             # all four gains multiplied by this in sampled mode
  substeps: 4                    # integration substeps per sampling period
  duration: 8.0                  # the rescaled loop is slower and rings: under 1 px from about 5.0 s

sampling_period: 0.015           # paper Sec. V.A: 15 ms, seconds
duration: 5.0                    # our choice, seconds (the image error is under 1 px from about 3.2 s)

frames:
  k: 19                          # paper Sec. V.A; it calls 19 images "necessary" for 38 unknowns
  policy: time                   # our choice: the paper does not say how frames are picked
  spacing: 0.05                  # our choice: one frame every 0.05 s (time policy)
  threshold: 0.01                # our choice: joint motion (rad) for the motion policy
  when_full: keep                # our choice: keep the first k frames

image_margin: 0.0                # our choice: px kept clear of the image border

sensing:                         # the pybullet plant only (vslib/plant_pybullet.py); optional
  features: rendered             # our choice: measured from the rendered image ("model": ideal)
  gear_ratios:                   # paper Sec. V: motor turns per joint turn, 480:49, 12:1, 384:49
    - [480.0, 49.0]
    - [12.0, 1.0]
    - [384.0, 49.0]
  encoder:
    enabled: true
    pulses_per_turn: 2000        # paper Sec. V: on the motors; 3.21e-4, 2.62e-4, 4.01e-4 rad at the joints
  velocity:
    method: difference           # paper Sec. V: joint velocities by differencing the angles
    filter_time_constant: 0.0    # our choice: seconds, 0 = no low-pass filter
  pixel_noise_std: 0.0           # our choice: px added to each coordinate (the image has its own)
  camera_latency_frames: 1       # our choice: the controller uses the previous image
  torque_limits:
    enabled: true
    motor_power_W: [20.0, 10.0, 10.0]   # paper Sec. V: Maxon DC motors
    no_load_speed_rpm: 8000.0    # our choice (not given): stall torque 4 P N / w0 = 0.94, 0.57, 0.37 N m
