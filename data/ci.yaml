# Small parameters for the CI smoke runs of the notebooks (tests/test_notebooks.py,
# `vslib notebooks --ci`): notebook stem -> papermill parameters. `expected_status` is for
# the tests only (the status a shortened run legitimately reports); it is not passed on.
01_one_point:
  duration: 0.6
  mode: "continuous"
  # 0.6 s is too short for the 1 px tolerance (reached after about 3.2 s): the run
  # completes with the error still decreasing, so summarize reports "not_converged".
  expected_status: not_converged
05_pybullet:
  duration: 0.6
  line_duration: 0.6
  mode: "rendered"
  # 0.6 s of the rescaled sampled loop leaves the error about 100 px from the goal (in
  # the full 8 s run, ideal sensing stays below 1 px from about 5 s; the configured
  # sensing only dips below it at the end): summarize reports "not_converged" (the status
  # is the point run's; the line run of experiment C, 0.6 s too, reports "not_converged"
  # in line_status).
  expected_status: not_converged
02_three_points:
  duration: 0.5
  mode: "continuous"
  # 1 s leaves about 10 px per point (the full 5 s run stops near 1.1 px, see the notebook):
  # the run completes above the 1 px tolerance, so summarize reports "not_converged".
  expected_status: not_converged
04_six_dof:
  duration: 0.5
  mode: "continuous"
  # 0.5 s leaves about 20 px (the full 8 s run with experiment B's gains reaches about
  # 2.5 px; the stiffer run of the notebook about 0.8 px): "not_converged".
  expected_status: not_converged
03_line:
  duration: 0.5
  mode: "continuous"
  # 0.5 s leaves the line ~65 px from its goal (within 1 px after about 3.8 s in the full
  # 5 s run): the run completes above the 1 px tolerance, so summarize_line reports
  # "not_converged".
  expected_status: not_converged
06_baselines:
  duration: 0.2
  mode: "continuous"
  experiments: ["A"]
  grid_stride: 10
  p3p_starts: 1
  processes: 1
  # the timing readings, chart and noise grid run too (about 3 s more at this size), so
  # that the summary's timing entry is there in CI as well
  # 0.2 s runs: experiment A's adaptive controller is still far from 1 px (about 3.2 s
  # at full size), so the summary's status is "not_converged".
  expected_status: not_converged
08_identifiability:
  # The rank study on A and C only (B and the PUMA cost seconds at any size), 0.3 s runs:
  # the least-squares model is still ~40 px off (median; below 1 px from about 1.4 s at
  # full size) and the image error far above 1 px: summary status "not_converged".
  duration: 0.3
  rank_duration: 0.3
  puma_duration: 0.15
  rank_experiments: ["A", "C"]
  n_poses: 12
  mode: "continuous"
  expected_status: not_converged
07_robustness:
  runs: 100
  duration: 0.5
  scheduler: "synchronous"
  # 100 runs of each sweep (A, B, C; a few hundred cost too much here: the twelve panels
  # of figures cost seconds of their own), each run 0.5 s simulated instead of 8 s (5 s
  # for the line), in the kernel without Dask (a LocalCluster costs seconds to start). No
  # run reaches the tolerance in 0.5 s, so the success rates are 0; the status is the
  # sweeps' ("completed": every sweep finished).
  expected_status: completed
