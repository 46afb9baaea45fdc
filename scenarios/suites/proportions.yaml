# proportions: obstacles of other proportions than the built-in tracks': 8-step stairs with 0.20 m and with 0.45 m
# treads, steps 0.3 m and 2 m long, gaps with 0.5 m landings, a 4 m approach. Each track file sits at the highest
# level of its terrain where policies/pie_sim.onnx succeeded at least 0.8 in `levels` on the development seeds
# (stairs 4, step and gap 3; on the unused seed 1000 the gap's was 2).
# 40 robots per track, Table II randomisation; a trial succeeds when the robot crosses the track's finish line (1 m
# past the last obstacle) without a fall or a body collision.
# The operator holds the track's heading (heading_gain, as in paper-table3): the 8-step stairs and the 4 m approach
# are long enough for a yaw drift to matter.
name: proportions
description: Obstacles of other proportions (long stairs, short and long steps, gaps with short landings, a long approach).
seed: 0
groups:
  - name: proportions
    tracks: [prop_stairs8_tread020, prop_stairs8_tread045, prop_step_short, prop_step_long, prop_gap_landing05,
             prop_approach4]
    robots: 40
    phases:
      - {name: track, command: [0.8, 0.0, 0.0], duration_s: 25.0, goal: finish, heading_gain: 1.0}
    termination: {stuck_window_s: 5.0, stuck_distance_m: 0.1}
thresholds:
  min_success_rate: 0.8
