# Grids of the timing studies of notebook 06 (vslib.multirate), read by
# vslib.multirate.load_timing_grids. Every value here is our choice: the paper gives its
# 15 ms sampling period and a 100 fps camera (Sec. V), not a servo rate or these grids.

joint_period: 0.001              # our choice: a 1 kHz servo rate (pybullet's physics step)
# our choice: every gain times this in the "*_scaled" readings of timing_study, a damping
# K1 that the 1 kHz joint loop keeps stable (below vslib.checks.max_stable_gain_scale at
# 1 ms, which notebook 06 prints), 4x the sampled.gain_scale of one_point.yaml
hybrid_gain_scale: 2.0e-3

stability_chart:                 # vslib.multirate.stability_chart
  K1_min: 1.0e-3                 # our choice: N m s/rad, log-spaced grid from here ...
  K1_max: 100.0                  # our choice: ... to here (the paper's K1 = 40 inside)
  K1_count: 21                   # our choice
  camera_periods_ms: [2, 4, 6, 8, 10, 12, 15, 20, 25, 30, 40]   # our choice (15: the paper's)

noise_latency:                   # vslib.multirate.noise_latency_study (pybullet, model features)
  pixel_noise_std: [0.0, 0.5, 1.0]      # our choice: px added to each image coordinate
  camera_latency_frames: [0, 1, 2]      # our choice: camera periods between capture and use
  duration: 8.0                  # our choice: s, one_point.yaml's sampled.duration
