# smoke-randomised: the smoke test under the paper's Table II domain randomisation, one draw per robot (5 robots,
# seeds from the suite seed): stand 5 s with a zero command, then walk 3 m forward on flat ground at 0.5 m/s.
name: smoke-randomised
description: Stand 5 s, then walk 3 m on flat ground at 0.5 m/s, Table II randomisation, 5 draws.
seed: 0
groups:
  - name: smoke-randomised
    terrains: [flat]
    robots: 5
    randomise: true
    phases:
      - {name: stand, command: [0.0, 0.0, 0.0], duration_s: 5.0, goal: survive}
      - {name: walk, command: [0.5, 0.0, 0.0], duration_s: 12.0, goal: distance, distance_m: 3.0}
thresholds:
  min_success_rate: 1.0
  min_phase_success: {stand: 1.0, walk: 1.0}
