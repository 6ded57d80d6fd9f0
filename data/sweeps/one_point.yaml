# Sweep over experiment A (Sec. V.A): the paper's initial estimates perturbed, and the true
# mount, the true point and the initial joints perturbed; the adaptive controller, the same
# controller with a frozen estimate, and with the true parameters (calibrated). Each value
# says where it comes from: "paper" (Sec. V.A of Wang, Liu, Zhou, T-RO 2008) or "our
# choice". Read by vslib.sweeps.load_sweep, which refuses unknown keys (the format: the
# docstring of vslib/sweeps.py).

sweep: one_point
description: >-
  Experiment A with perturbed initial estimates, mount, point and initial joints.
experiment: ../experiments/one_point.yaml   # paper Sec. V.A (its base values; see that file)
runs: 1000                       # our choice: the default size (vslib sweep --runs overrides)
seed: 0                          # our choice
design: axes                     # our choice: each run perturbs one quantity (region of attraction per axis)
controllers: [adaptive, frozen, calibrated]   # paper (adaptive) and two baselines, our choice
Gamma_variants: {}               # none here: notebook 07 adds a small Gamma (its parameter)
duration: null                   # the experiment's sampled.duration (8 s, our choice there)
trace_dt: 0.1                    # our choice: s between points of the error trace
chunk_size: null                 # our choice: automatic (vslib.sweeps.auto_chunk_size)
success:
  tolerance_px: 1.0              # our choice (the paper's figures converge to ~0 px)
  by_time_s: null                # our choice: the default, below the tolerance over the last 0.5 s (vslib.sweeps.settled_by)
reprojection:
  poses: 50                      # our choice: held-out poses for the reprojection error
  seed: 0                        # our choice
  spread: 0.3                    # our choice: rad around q(0), as vslib.checks.held_out_poses
uncertainty:                     # the size of each is drawn uniformly in [low, high] (our choice)
  intrinsics_pct: {low: 0.0, high: 90.0}        # our choice: au, av, u0, v0 of the paper's K_hat, +-%
  T_hat_rotation_deg: {low: 0.0, high: 60.0, axis: random}   # our choice: the paper's T_hat turned
  x_hat_offset_m: {low: 0.0, high: 1.0}         # our choice: the paper's x_hat moved (m)
  mount_rotation_deg: {low: 0.0, high: 5.0}     # our choice: the true camera turned in its mount
  mount_translation_m: {low: 0.0, high: 0.02}   # our choice: the true camera moved in its mount (m)
  feature_offset_m: {low: 0.0, high: 0.02}      # our choice: the true point moved (m)
  joint_offset_rad: {low: 0.0, high: 0.05}      # our choice: q(0) moved (norm, rad)
