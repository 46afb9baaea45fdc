"""The trainer of the project's reference policies (optional extra ``train``: torch and rsl-rl-lib).

Nothing here runs on the robot. The environment (:mod:`pie_deploy.train.envs.legged`) is built from the same parts as a
``sim-check`` trial: ``hal/sim/lite3.xml`` through :func:`hal.sim.model.build_model`, the PD drive in MuJoCo's
actuators with the card's gains and the deploy safety guard's target clipping, the Table II randomisation
(:mod:`hal.sim.randomisation`), box terrain (:mod:`hal.sim.terrain`) and the deployment's
:class:`~pie_deploy.control.observation.ObservationBuilder` scales, clips and joint map.

Modules: :mod:`.config` (every number of a run), :mod:`.trainer` (PPO loop, checkpoints, logs), :mod:`.export`
(ONNX with card and provenance), :mod:`.stages` (what ``pie-deploy train blind|teacher|pie`` runs); packages
:mod:`.envs` (the vectorised environment: robots, plants, terrain, rewards) and :mod:`.student` (the PIE student
by DAgger, its inputs and targets, the training parity log).
"""
