# proportions suite: a step block 2 m long (the built-in step: 1.0 m long). Level 3 (0.225 m): the highest step
# level where policies/pie_sim.onnx succeeds at least 0.8 in `levels`.
name: prop_step_long
description: A step 2 m long.
segments:
  - kind: step
    level: 3
shapes:
  - {length: 2.0}
