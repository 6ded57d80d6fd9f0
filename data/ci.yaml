01_one_point:
  duration: 0.6
  mode: "continuous"
  # 0.6 s is too short for the 1 px tolerance (reached after about 3.3 s): the run
  # completes with the error still decreasing, so summarize reports "not_converged".
  expected_status: not_converged
