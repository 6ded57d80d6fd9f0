# The numbers the README quotes, each tied to the full-size run that gives it: `in` the
# document, its `text` with {placeholders}, `from` the notebook whose summary.json holds the
# values (or the configuration file, for a setting the prose quotes), and each value as
# `key[:format]` (docs/numbers.py explains the syntax). `make figures` checks every phrase
# against the new summaries (python docs/numbers.py); tests/test_docs_numbers.py checks
# that every phrase is still in its document, and the settings against their files.

# -- Prop. 3 and the 3-DOF arm (notebook 01) ---------------------------------------------
- in: README.md
  text: "at most **{generic} of the {n}** parameters are identifiable"
  from: 01_one_point
  values: {generic: generic_identifiability_rank, n: n_params}
- in: README.md
  text: "{frames} frames along a servo trajectory identify far fewer ({rank} in the continuous run of experiment A, {sampled} in the sampled one)"
  from: 01_one_point
  values: {frames: n_frames, rank: "identifiability_rank_by_mode/continuous", sampled: "identifiability_rank_by_mode/sampled"}
- in: README.md
  text: "the sampled mode with all four gains multiplied by `{scale}`"
  from: 01_one_point
  values: {scale: "sampled_gain_scale:.0e"}

# -- lines (notebook 03) -------------------------------------------------------------------
- in: README.md
  text: "At most {six} can be identified on a generic 6-DOF arm"
  from: 03_line
  values: {six: rank_minimal_6dof}
- in: README.md
  text: "and {three} on the paper's 3-DOF arm; the paper's {paper}"
  from: 03_line
  values: {three: rank_paper, paper: n_params_paper}
- in: README.md
  text: "taken literally, B = 5 moves the joints at about {speed} rad/s"
  from: 03_line
  values: {speed: "joint_speed_scale_at_B5_rad_s:.1e"}
- in: README.md
  text: "instead of {t} s to reach 1 px"
  from: 03_line
  values: {t: "time_to_1px_s:.1f"}
- in: README.md
  text: "only about a quarter ({pct} %) of forward-facing configurations see it"
  from: 03_line
  values: {pct: "estimate_visible_fraction_forward*100:.0f"}
- in: README.md
  text: "({cm} cm and {deg} deg from it)"
  from: 03_line
  values: {cm: "estimate_distance_to_true_line_m*100:.1f", deg: "estimate_angle_to_true_line_deg:.1f"}

# -- three points (notebook 02) ------------------------------------------------------------
- in: README.md
  text: "the final errors are {low}-{high} px after 5 s"
  from: 02_three_points
  values: {low: "final_error_per_point_px[min]:.3g", high: "final_error_per_point_px[max]:.3g"}
- in: README.md
  text: "the arm stops {dq} rad from the desired joints along a direction the image barely sees (time constant {tau} s)"
  from: 02_three_points
  values: {dq: "final_joint_error:.3f", tau: "slowest_time_constant_s:.0f"}
- in: README.md
  text: "with the true parameters the run ends at {px} px"
  from: 02_three_points
  values: {px: "calibrated_final_error_px:.2f"}
- in: README.md
  text: "and from another start (`q0 = ({q1}, {q2}, {q3})`)"
  from: 02_three_points
  values: {q1: "other_start_joints[0]:.2f", q2: "other_start_joints[1]:.2f", q3: "other_start_joints[2]:.2f"}
- in: README.md
  text: "both end at {px} px"
  from: 02_three_points
  values: {px: "other_start_final_error_px:.2f"}
- in: README.md
  text: "both end at {px} px"
  from: 02_three_points
  values: {px: "other_start_calibrated_final_error_px:.2f"}
- in: README.md
  text: "{frames} frames identify {rank} of the {n} shared parameters"
  from: 02_three_points
  values: {frames: n_frames, rank: identifiability_rank, n: n_params}

# -- the PUMA 560 (notebook 04) ------------------------------------------------------------
- in: README.md
  text: "(slowest time constants at the goal {slow} s and {next} s; {px} px after 8 s)"
  from: 04_six_dof
  values: {slow: "time_constants_s[0]:.0f", next: "time_constants_s[1]:.0f", px: "final_error_px:.1f"}
- in: README.md
  text: "a point's error climbs back by up to {rise} px"
  from: 04_six_dof
  values: {rise: "largest_error_rise_px:.0f"}
- in: README.md
  text: "they are below 1 px from {t} s on ({px} px at 8 s)"
  from: 04_six_dof
  values: {t: "stiff_visual_gains/time_to_1px_s:.1f", px: "stiff_visual_gains/final_error_px:.2f"}
- in: README.md
  text: "Random frames reach the full rank {rank} with 15 frames"
  from: 04_six_dof
  values: {rank: "random_ranks/spread 0.05, 15 frames"}
- in: README.md
  text: "({rank} with the {frames} stored frames)"
  from: 04_six_dof
  values: {rank: identifiability_rank, frames: n_frames}
- in: README.md
  text: "(largest stable common gain scale {scale} for the links alone)"
  from: 04_six_dof
  values: {scale: "max_stable_gain_scale:.1e"}
- in: README.md
  text: "(at 1 s they are still {low}-{high} px away)"
  from: 02_three_points
  values: {low: "errors_at_1s_px[min]:.0f", high: "errors_at_1s_px[max]:.0f"}
- in: README.md
  text: "{zero} columns are identically zero on this arm"
  from: 02_three_points
  values: {zero: zero_columns}
- in: README.md
  text: "(`|p_l| = au av |u_y|`, about {pl})"
  from: 03_line
  values: {pl: "fixed_parameter_magnitude:.1e"}
- in: README.md
  text: "gives the paper's torques only if its unstated `p_l` had magnitude {pl}"
  from: 03_line
  # B / |p_l| of the paper's B = 5 equals ours, 5e6 / |p_l|: |p_l|_paper = |p_l| x 1e-6
  values: {pl: "fixed_parameter_magnitude*1e-6:.1f"}
- in: README.md
  text: "with 1e5 it is still about {px} px away after 10 s, and 1e6 needs {t} s"
  from: 03_line
  values: {px: "gamma_study/1e+05/final_error_px:.0f", t: "gamma_study/1e+06/time_to_1px_s:.1f"}
- in: README.md
  text: "(the joint paths still differ by only {gap} rad)"
  from: 03_line
  values: {gap: "joint_path_gap_paper_minimal_rad:.1e"}
- in: README.md
  text: "differ by a factor of {low}-{high} along the run"
  from: 03_line
  values: {low: "L_singular_value_ratio_min:.0f", high: "L_singular_value_ratio_max:.0f"}
- in: README.md
  text: "in the first {t} s a point's error climbs back"
  from: 04_six_dof
  values: {t: "last_error_rise_s:.1f"}
- in: README.md
  text: "adapts the block of Theta that multiplies R about {ratio} times faster"
  from: 03_line
  values: {ratio: "theta_R_block_rate_ratio_paper_minimal:.1f"}
- in: README.md
  text: "**Lines: {paper} products overcount, and {minimal} combinations are all there is.**"
  from: 03_line
  values: {paper: n_products_paper, minimal: rank_products_6dof}
- in: README.md
  text: "({frames} frames suffice, not the paper's 54)"
  from: 03_line
  values: {frames: frames_reaching_rank_6dof}
- in: README.md
  text: "With `B`, `K3` and `Gamma` {scale} times larger"
  from: 04_six_dof
  values: {scale: "stiff_visual_gains/gain_scale:g"}
- in: README.md
  text: "which equals the literal gains on an arm {heavier} times heavier"
  from: 01_one_point
  values: {heavier: "1/sampled_gain_scale:.0f"}

# -- the Monte-Carlo sweeps (notebook 07): the size of each of the three ------------------
- in: README.md
  text: "Over {n} perturbed starts each"
  from: 07_robustness
  values: {n: n_runs}
- in: README.md
  text: "Over {n} perturbed starts each"
  from: 07_robustness
  values: {n: "three_points/n_runs"}
- in: README.md
  text: "Over {n} perturbed starts each"
  from: 07_robustness
  values: {n: "line/n_runs"}

# -- the baselines (notebook 06) -----------------------------------------------------------
- in: README.md
  text: "it ends worse than it starts on A ({a0} -> {a1} px), C ({c0} -> {c1} px) and the PUMA ({p0} -> {p1} px), and better on B ({b0} -> {b1} px)"
  from: 06_baselines
  values: {a0: "adaptive_reprojection_px/A/start:.0f", a1: "adaptive_reprojection_px/A/end:.0f", c0: "adaptive_reprojection_px/C/start:.0f", c1: "adaptive_reprojection_px/C/end:.0f", p0: "adaptive_reprojection_px/six_dof/start:.0f", p1: "adaptive_reprojection_px/six_dof/end:.0f", b0: "adaptive_reprojection_px/B/start:.0f", b1: "adaptive_reprojection_px/B/end:.0f"}

# -- settings the prose quotes, from the configuration files (checked by make test) --------
- in: README.md
  text: "the tolerance is {px} px, and"
  from: data/sweeps/one_point.yaml
  values: {px: "success/tolerance_px:g"}
- in: README.md
  text: "the tolerance is {px} px, and"
  from: data/sweeps/line.yaml
  values: {px: "success/tolerance_px:g"}
- in: README.md
  text: "and {px} px for B, whose own sampled run ends above 1 px"
  from: data/sweeps/three_points.yaml
  values: {px: "success/tolerance_px:g"}
- in: README.md
  text: "the paper's `K1 = {K1}` is unstable under its own {ms} ms hold"
  from: data/experiments/one_point.yaml
  values: {K1: "gains/K1", ms: "sampling_period*1000:.0f"}
- in: README.md
  text: "Held at {ms} ms, the literal gains diverge"
  from: data/experiments/one_point.yaml
  values: {ms: "sampling_period*1000:.0f"}
- in: README.md
  text: "(looking along link 3, {behind} cm behind the tip and {side} cm to its side"
  from: data/experiments/one_point.yaml
  values: {behind: "camera/true/T_ec/translation[0]*-100:.0f", side: "camera/true/T_ec/translation[2]*100:.0f"}
- in: README.md
  text: "and so they do with a {rate} kHz digital joint loop"
  from: data/timing.yaml
  values: {rate: "1/joint_period*0.001:.0f"}
- in: README.md
  text: "we choose `B = {B}`"
  from: data/experiments/line.yaml
  values: {B: "gains/B:.0e"}
- in: README.md
  text: "Gamma is not given; we use {Gamma}"
  from: data/experiments/line.yaml
  values: {Gamma: "gains/Gamma:.0e"}
- in: README.md
  text: "the frozen estimate alone succeeds on {A} of A's and {B} of B's, the adaptive law alone on {a} and {b}"
  from: 07_robustness
  values: {A: "paired_with_adaptive/frozen/only_first", B: "three_points/paired_with_adaptive/frozen/only_first", a: "paired_with_adaptive/frozen/only_second", b: "three_points/paired_with_adaptive/frozen/only_second"}
- in: README.md
  text: "on the line few runs of any controller settle within its 5 s (adaptive {adaptive} % and frozen {frozen} %, the calibrated law {calibrated} %)"
  from: 07_robustness
  values: {adaptive: "line/success_rate/adaptive*100:.0f", frozen: "line/success_rate/frozen*100:.0f", calibrated: "line/success_rate/calibrated*100:.0f"}
- in: README.md
  text: "succeeds when its error stays below the tolerance over its last {window} s"
  from: 07_robustness
  values: {window: "success_window_s:g"}
