# paper-table3: the PIE paper's Table III protocol. Per terrain (gap, stairs, step) a column of ten levels of
# increasing difficulty; each robot starts at level 1 and keeps going until it terminates (fall or body
# collision) or crosses the end of level 10. The metric is the mean terminated level (10 = the whole column).
# Each robot draws its own Table II randomisation. The paper ran 40 columns x 100 robots per terrain; the
# defaults here are small: `--columns 40 --robots 100` reproduces the paper's count.
# The columns are 35-48 m long (gap, step, stairs): 90 s at 0.8 m/s leaves room for a careful policy.
# The operator holds the track's heading over the long columns (heading_gain: a yaw-rate command towards +x, as
# legged_gym's heading command): at wz 0 alone a small yaw drift walks a robot off a 2 m wide track before level 10.
name: paper-table3
description: Mean terminated level over columns of ten levels (gap, stairs, step), Table II randomisation.
seed: 0
groups:
  - name: table3
    terrains: [gap, stairs, step]
    column: true
    variants: 2
    robots: 4
    phases:
      - {name: column, command: [0.8, 0.0, 0.0], duration_s: 90.0, goal: finish, heading_gain: 1.0}
    termination: {stuck_window_s: 5.0, stuck_distance_m: 0.1}
thresholds:
  min_mean_terminated_level: {all: 8.0}
