01_one_point:
  duration: 0.6
  mode: "continuous"
