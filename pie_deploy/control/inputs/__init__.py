"""What the operator tells the controller: events (start, stop, emergency stop, reset, quit) from keys, a gamepad or a
script, and velocity commands (constant, from a profile, stepped by keys or sticks)."""
