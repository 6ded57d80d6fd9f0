# Baselines, ablations and regions of attraction of notebook 06 (vslib.baselines).
# Every value is our choice (the paper has no baselines); read by
# vslib.baselines.load_baselines, which refuses unknown keys.

ibvs:                            # classical IBVS, vslib.control.ClassicalIBVSController
  lambda: 2.0                    # 1/s: an ideal exponential decrease takes 180 px to 1 px in 2.6 s
  Kv: null                       # N m s/rad; null: the experiment's K1 (the same damping as (38))
  depth: current                 # Z_hat of the controller's camera model at the current joints
  mapping: joint                 # qd_ref = -lambda (L J_c)^+ e (see the class docstring)

held_out_poses: 200              # poses for the reprojection error (vslib.checks.held_out_poses)

experiments:                     # the table of each experiment; durations: null = the file's
  A: {file: experiments/one_point.yaml}
  B: {file: experiments/three_points.yaml}
  C: {file: experiments/line.yaml}
  six_dof: {file: experiments/six_dof.yaml}

gamma_sweep:                     # experiment A, continuous, adaptive controller
  exponents: [-3, -2, -1, 0, 1, 2, 3, 4, 5, 6]   # Gamma = 10 ** exponent (the paper: 5000)
  duration: 5.0                  # s, experiment A's

policies: [time, motion]         # frame policies of vslib.estimation

roa:                             # region of attraction in the initial estimate, experiment A
  # three slices through the paper's estimate (rotation 0 = scale 1 = the paper's: listed once)
  rotation_deg: [0, 20, 40, 50, 60, 70, 80, 100, 140, 180]   # T_hat turned about the optical axis
  intrinsics_error_scale: [0, 2, 4, 8]       # K_hat = K + s (K_hat_paper - K)
  x_hat_error_scale: [-1, 0, 2, 4]           # x_hat = x + s (x_hat_paper - x)
  duration: 5.0                  # s: success = below tolerance_px over the last 0.5 s, no stop
  tolerance_px: 1.0
  mode: continuous               # the setting of the theory, and 0.2-0.5 s a run
  controllers: [adaptive, frozen, ibvs_wrong]

p3p:                             # three image points, six joints (Sec. III.E)
  experiment: six_dof
  points: [0, 1, 2]              # three of the four points of six_dof.yaml
  starts: 12                     # random starts tried
  spread_rad: 0.3                # q0 = qd + U(-spread, spread) per joint (about 1 in 100 keeps the points in view)
  duration: 4.0                  # s: the calibrated IBVS reaches 1 px in about 2.4 s on six_dof.yaml
  mode: continuous
  controller: ibvs_true
  tolerance_px: 1.0
  position_tolerance_m: 0.01     # a camera farther than this from its desired pose is "wrong"
  rotation_tolerance_deg: 2.0
