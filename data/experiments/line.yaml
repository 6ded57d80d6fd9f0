# Experiment C of the paper (Sec. V.C): regulation of one image line with the 3-DOF arm.
# Each value says where it comes from: "paper" (Sec. V.C of Wang, Liu, Zhou, T-RO 2008),
# "experiment A" (the same choice as data/experiments/one_point.yaml) or "our choice"
# (the paper does not give it). Read by vslib.config.load_config; the notebook
# notebooks/03_line.ipynb shows every number quoted below.

experiment: line
description: >-
  One line, uncalibrated eye-in-hand camera, 3-DOF arm (paper Sec. V.C, Figs. 11-13).
robot: paper_arm                 # paper Sec. V: the 3-DOF arm (model in vslib/robots.py)

camera:
  true:
    # paper Sec. V (the same camera as experiments A and B): true intrinsics, pixels.
    intrinsics: {au: 2182.0, av: 2186.0, u0: 340.0, v0: 199.0}
    width: 640                   # experiment A (not given by the paper)
    height: 480                  # experiment A; au ~ 2182 px: a narrow ~17 deg field of view
    # Experiment A: the camera looks along link 3 (camera z = EE x, camera x = EE z,
    # camera y = -EE y), 3 cm behind and 2 cm beside the tip.
    T_ec:
      rotation:
        - [0.0, 0.0, 1.0]
        - [0.0, -1.0, 0.0]
        - [1.0, 0.0, 0.0]
      translation: [-0.03, 0.0, 0.02]
  initial_estimate:
    # paper Sec. V.C: initial intrinsics au = av = 3000, u0 = v0 = 300.
    intrinsics: {au: 3000.0, av: 3000.0, u0: 300.0, v0: 300.0}
    # paper Sec. V.A-B (C does not repeat it; we read it as unchanged): the initial
    # T_hat, read as T_ec^-1 as in experiment A.
    T_ce:
      - [-0.3, 0.0, 0.95, 0.0]
      - [0.0, -1.0, 0.0, 0.0]
      - [0.95, 0.0, 0.3, 1.0]
      - [0.0, 0.0, 0.0, 1.0]

features:
  lines:
    true:
      # Our choice (the paper gives only the estimate): a line close to the paper's
      # initial estimate below (the estimate's point lies 2.3 cm from this line, and the
      # directions differ by 2.9 deg), nearly horizontal, 0.2 m in front of the camera
      # when the arm faces it (q1 ~ 1.45 rad). Reasons: (1) the ~17 deg field of view must
      # hold it at q0 and at the goal; (2) the paper's literal estimate is then a plausible
      # one: seen through the initial camera estimate its image line crosses the image at
      # q0, and its model pushes the arm the right way. That depends on the joints, not on
      # the line: at experiment A's q0 (q1 = 0.05, the arm facing straight ahead) the
      # estimated line lies far outside the image and, for a line ahead of the arm, the
      # initial torque points away from the goal; over random forward-facing
      # configurations (camera axis within 45 deg of the base x axis) about a quarter see
      # the estimated line (the notebook shows all three). (3) With the sign rule of
      # vslib.lines the truth's fixed parameter N31*u2 has the estimate's sign (+1).
      point: [0.03, 0.38, 0.09]
      direction: [0.7, 0.75, 0.05]       # normalized by the library
    initial_estimate:                    # paper Sec. V.C: (xP_hat, u_hat)
      point: [0.02, 0.4, 0.1]
      direction: [0.6, 0.6, 0.01]
    # "paper": the 108 products of Eqs. (22)-(25), 107 estimated; "minimal": the 54
    # independent combinations (entries of Theta), 53 estimated. Same b, not the same
    # loop: with the same Gamma the 108 form moves the block of Theta that multiplies R
    # 3x faster (three products per entry), the other block at the same rate; with
    # Gamma = 1e7 the joint paths still differ by only ~1.5e-4 rad.
    parameterization: paper
    # Our choice (the paper's p_l of Eq. (28) leaves a trivial solution, see vslib.lines):
    # the term-(24) product N31*u2 = au*av*u_y here, fixed to +1 after division by |p_l|.
    fixed_parameter: N31*u2
    min_chord_px: 50.0                   # our choice: the line counts as visible while
                                         # >= 50 px of it lie inside the image

joints:                          # our choice, rad
  # The line starts ~108 px from its goal (offset at the image centre) and 1.1 deg from
  # parallel to it (Remark 3: this arm cannot roll the camera).
  initial: [1.47, 0.78, -1.06]
  desired: [1.45, 0.75, -1.05]   # nd is the true line's normal here
  initial_velocity: [0.0, 0.0, 0.0]

gains:                           # scalars mean gain * I
  K1: 100                        # paper Sec. V.C: joint damping, 3 x 3
  # paper Sec. V.C: B = 5 with its own normalization, which it does not define (its p_l
  # of Eq. (28) multiplies nothing). The torque (62) depends on B / |p_l| only: the
  # scaled L_hat, c_hat are the unscaled ones over |p_l|. Ours is |p_l| = au av |u_y| =
  # 3.5e6 (unit u). Our B = 5.0e6 is a choice: the line is within 1 px of its goal after
  # ~3.8 s (continuous mode). It gives the paper's torques only if the paper's unstated
  # p_l had magnitude 3.5 (the same B / |p_l|), which we cannot check. With B = 5
  # literally, the joint speed scale |K1^-1 tau| at q0 is ~2.5e-8 rad/s (the notebook
  # shows it).
  B: 5.0e+6
  K3: 0.01                       # paper Sec. V.C: frame-error gain, 3 x 3
  # Our choice (the paper gives none): Gamma = 1e7 (times I, 107 x 107). The Slotine-Li
  # term Gamma^-1 Yl' qd cancels the visual torque of (62) within ~Gamma / |Yl|^2 seconds
  # (|Yl| ~ 1e4 at q0, since B dn ~ 3e3): with Gamma = 1e3 it does so before the arm has
  # moved, and the arm stops at a spurious rest point where L_hat' B dn = 0, dn != 0 (all
  # frames taken at one configuration cannot identify theta; the notebook shows it).
  # Gamma = 1e7 lets the servo (time constant ~1 s) act first: within 1 px after 3.8 s,
  # against 7.2 s with Gamma = 1e6, while with 1e5 the line is still ~97 px away after
  # 10 s and with 1e3 it never moves (the notebook shows all four). The price is an
  # estimator far slower than the run, so theta_hat stays far from the truth (Fig. 13).
  Gamma: 1.0e+7

sampled:                         # our choice, for the sampled (zero-order-hold) mode only
  # The held damping loop is stable only for gains x s < 2.4e-4 at q0 (K1 = 100 on this
  # light arm, 27 ms hold: vslib.checks.max_stable_gain_scale; the literal poles reach
  # -8400). Multiplying all four gains by s is the literal closed loop on an arm of
  # inertia H / s (damping ratio x sqrt(s)). s = 1e-4: poles 0.16-0.97; a smaller s
  # (5e-5) makes the image loop underdamped (the line overshoots by ~25 px).
  gain_scale: 1.0e-4
  substeps: 4

sampling_period: 0.027           # paper Sec. V.C: 27 ms, seconds
duration: 5.0                    # our choice, seconds (the line is within 1 px by ~3.8 s)

frames:
  k: 54                          # paper Sec. V.C: 54 stored frames for 107 unknowns
  policy: time                   # our choice: the paper does not say how frames are picked
  spacing: 0.027                 # our choice: one frame per camera period until 54 stored
  threshold: 0.005               # our choice: joint motion (rad) for the motion policy
  when_full: keep                # our choice: keep the first k frames

image_margin: 0.0                # our choice: px kept clear of the image border
