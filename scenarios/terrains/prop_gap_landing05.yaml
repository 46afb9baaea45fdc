# proportions suite: three gaps with 0.5 m landings between them (the built-in gap: 1.5 m of flat ground after it,
# then 1.5 m of run-up to the next). Level 3 (0.3 m): the highest gap level where policies/pie_sim.onnx succeeded
# at least 0.8 in `levels` on the development seeds (suite seed 0, seed 7); on the unused seed 1000 it crossed the
# 0.3 m gap 0.7 of the time, the 0.2 m gap 0.8.
name: prop_gap_landing05
description: Three gaps, 0.5 m platforms between them.
segments:
  - kind: gap
    level: 3
  - kind: gap
    level: 3
  - kind: gap
    level: 3
shapes:
  - {landing: 0.5}
  - {segment: 1, approach: 0.0}
  - {segment: 2, approach: 0.0}
