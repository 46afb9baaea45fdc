# paper-table3-full: the PIE paper's Table III protocol at its full size: 3 terrains (gap, stairs, step) x 40
# columns x 100 robots = 12,000 column trials of up to 90 s each. Before the rest starts, six of its trials (two
# per terrain) are run and timed, and sim-check prints the cost extrapolated from them: core-hours, and the wall
# time on the executor it runs on (a night on a workstation, minutes on a cluster: `--executor ray --address`).
# `--estimate` stops after the estimate; with `--out DIR` the measured trials count and `--resume DIR` goes on.
# The operator holds the track's heading over the long columns (heading_gain, as in paper-table3).
name: paper-table3-full
description: Table III at full size (3 terrains x 40 columns x 100 robots), priced from a measured sample first.
seed: 0
estimate_sample: 6
groups:
  - name: table3
    terrains: [gap, stairs, step]
    column: true
    variants: 40
    robots: 100
    phases:
      - {name: column, command: [0.8, 0.0, 0.0], duration_s: 90.0, goal: finish, heading_gain: 1.0}
    termination: {stuck_window_s: 5.0, stuck_distance_m: 0.1}
thresholds:
  min_mean_terminated_level: {all: 8.0}
