# proportions suite: eight steps up and eight down on 0.20 m treads (the built-in stairs: three on 0.30 m). Level 4
# (0.1 m rises): the highest stairs level where policies/pie_sim.onnx succeeds at least 0.8 in `levels`.
name: prop_stairs8_tread020
description: Eight stairs up and eight down, 0.20 m treads.
segments:
  - kind: stairs
    level: 4
shapes:
  - {stair_count: 8, tread: 0.20}
