# proportions suite: a step after 4 m of flat run-up (the built-in tracks: 1.5 m), so that the policy sees it from
# far and must remember it as it comes close. Level 3 (0.225 m): the highest step level where
# policies/pie_sim.onnx succeeds at least 0.8 in `levels`.
name: prop_approach4
description: A step after a 4 m approach.
approach: 4.0
segments:
  - kind: step
    level: 3
