"""The vectorised training environment: :mod:`.legged` (N simulated Lite3s, rsl-rl's ``VecEnv``), :mod:`.plant`
(one robot's randomised MuJoCo model), :mod:`.terrain` (rough and staircase patches) and :mod:`.rewards`."""
