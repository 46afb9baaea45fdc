# The default command profile of `pie-deploy run --robot sim` (simulation only): stand, walk forward, turn, stop.
# Times are seconds from the start of the policy phase (after the stand-up); values vx m/s, vy m/s, wz rad/s.
points:
  - [0.0, 0.0, 0.0, 0.0]   # stand
  - [1.0, 0.5, 0.0, 0.0]   # walk forward at 0.5 m/s
  - [3.5, 0.3, 0.0, 0.8]   # turn left while walking
  - [5.5, 0.0, 0.0, 0.0]   # stop
interpolation: step
