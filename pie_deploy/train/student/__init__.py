"""The PIE student: :mod:`.dagger` (DAgger from a teacher's PPO checkpoint), :mod:`.perception` (what the student
sees and what its estimator heads learn, per robot, with the deployment's own classes) and :mod:`.parity_log` (the
training environment's parity log)."""
