# Small parameters for the CI smoke runs of the notebooks (tests/test_notebooks.py,
# `vslib notebooks --ci`): notebook stem -> papermill parameters. `expected_status` is for
# the tests only (the status a shortened run legitimately reports); it is not passed on.
# Every shortened run ends with its error far above the 1 px tolerance (each notebook
# prints it; the full-size runs and their numbers are in the notebooks and the README), so
# summarize reports "not_converged" (07: see its entry).
01_one_point:
  duration: 0.6
  mode: "continuous"
  expected_status: not_converged
05_pybullet:
  duration: 0.6
  line_duration: 0.6
  mode: "rendered"
  # the status is the point run's; the line run of experiment C, as short, reports
  # "not_converged" in line_status
  expected_status: not_converged
02_three_points:
  duration: 0.5
  mode: "continuous"
  expected_status: not_converged
04_six_dof:
  duration: 0.5
  mode: "continuous"
  expected_status: not_converged
03_line:
  duration: 0.5
  mode: "continuous"
  expected_status: not_converged
06_baselines:
  duration: 0.2
  mode: "continuous"
  experiments: ["A"]
  grid_stride: 10
  p3p_starts: 1
  processes: 1
  # the timing readings, chart and noise grid run too, so that the summary's timing entry
  # is there in CI as well; the summary's status is experiment A's adaptive run's
  expected_status: not_converged
08_identifiability:
  # The rank study on A and C only (B and the PUMA cost seconds at any size), short runs:
  # the least-squares model and the image error are still far from their ends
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
