"""Where sim-check's trials run, behind one interface (:class:`~.runner.Executor`): in this process, in a pool of
worker processes (:mod:`.pool`, the default) or as Ray tasks on a local instance or a cluster (:mod:`.ray_cluster`).
Every executor runs the same self-contained task (:mod:`.tasks`: a trial id plus the policy's content), so the
results are identical whichever runs them; :mod:`.store` appends them to an output folder as they end (resumable),
and :mod:`.estimate` prices a suite from a measured sample before it starts."""
