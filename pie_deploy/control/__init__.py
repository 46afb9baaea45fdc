"""The control loop: observation and depth input, the state machine and controller, the fixed-rate loop, the
safety guard, operator keys and velocity commands."""
