"""What the PIE student sees, and what its estimator heads learn, for every robot of a `LeggedEnv`.

Inputs are made by the deployment's own classes, one set per robot: `ProprioHistory` (the card's H1 history,
order and reset) and `DepthStack` over `DepthPipeline` (cadence, delay, H2 stack, crop, clip,
normalisation), fed by `hal.sim.camera.DepthRenderer` (the trials' renderer, casting with the compiled
`hal.sim.grid_caster`: the trials' ``mj_multiRay`` distances, bit for bit) looking at the robot's own terrain (the
terrain geoms of its own physics model, so a new patch costs no second model) at the card's depth rate, in each
robot's episode time; the frames due at a step are rendered together by `hal.sim.camera.BatchDepthRenderer`,
bit-identical to one renderer's alone. So the student trains on the arrays the runner gives it on the robot, not on
a re-implementation of them.

Targets come from the simulator, in the units of the card's outputs:

* ``v_hat`` (N, 3): base linear velocity in the base frame, m/s;
* ``foot_clearance`` (N, 4): each foot sphere's bottom above the terrain straight below it, m, in the card's leg
  order (what the trial monitor scores against);
* ``height_map`` (N, P): the card's grid around the base, ``HeightMapSpec.metres`` times its ``scale``.
"""

from __future__ import annotations

import numpy as np

from hal.sim.camera import BatchDepthRenderer, CameraErrors, DepthRenderer, PendingFrames
from hal.types import DepthFrame
from pie_deploy.control.depth import DepthStack
from pie_deploy.control.observation import ProprioHistory
from pie_deploy.policy.card import PolicyCard
from pie_deploy.train.envs.legged import LeggedEnv

SDK_LEGS = ("FL", "FR", "HL", "HR")


class StudentView:
    """Per-robot history, depth stack and renderer of ``env`` under ``card`` (a ``pie`` card); ``errors`` the
    camera's (none by default), on a new patch's camera with probability ``errors_share`` (else none; drawn from the
    view's own random stream)."""

    def __init__(
        self, env: LeggedEnv, card: PolicyCard, errors: CameraErrors | None = None, errors_share: float = 1.0
    ) -> None:
        if card.depth is None or card.height_map is None:
            raise ValueError("the student's card needs a depth spec and a height-map grid")
        self.env, self.card = env, card
        self.errors = errors
        self.errors_share = errors_share
        self._camera_rng = np.random.default_rng([env.seed, 7919])  # the cameras' draw, apart from the env's stream
        self.with_errors = np.zeros(env.num_envs, dtype=bool)  # each robot's current camera has `errors`
        n = env.num_envs
        spec = card.depth
        self.histories = [ProprioHistory(card) for _ in range(n)]
        self.stacks = [DepthStack(spec) for _ in range(n)]
        self._renderers: list[DepthRenderer | None] = [None] * n
        self._rendered_model: list[object] = [None] * n
        self._next_frame = np.zeros(n)
        self.period_s = 1.0 / spec.rate_hz
        self.history = np.zeros((n, *card.proprio_input_shape[1:]), dtype=np.float32)
        self.depth = np.zeros((n, *spec.input_shape[1:]), dtype=np.float32)
        self.changed = np.ones(n, dtype=bool)
        self.stale = np.zeros(n, dtype=bool)
        self.frames: list[DepthFrame | None] = [None] * n  # the raw frame each robot rendered this step, if any
        legs = [name.split("_")[0] for name in card.joint_names[::3]]
        self.foot_order = np.array([SDK_LEGS.index(leg) for leg in legs])
        self._seed = env.seed
        # Ray casting is much of a DAgger rollout: the renderers cast with the compiled grid caster (the trials'
        # mj_multiRay distances, bit for bit, 3-5x faster; hal.sim.grid_caster), which releases the GIL, so the due
        # frames render on as many threads as the physics uses. Each robot's renderer has its own random stream: the
        # frames are the same whatever the threads' order.
        self.batch = BatchDepthRenderer(env.cfg.threads)
        self._pending: tuple[np.ndarray, np.ndarray, PendingFrames] | None = None

    def reset(self, ids: np.ndarray) -> None:
        """Episode starts for robots ``ids``: empty histories and stacks, a depth frame at once."""
        for i in ids:
            self.histories[i].reset()
            self.stacks[i].reset()
            self._next_frame[i] = 0.0

    def _renderer(self, i: int) -> DepthRenderer:
        model = self.env.plants[i].model  # a new patch is a new model
        if self._renderers[i] is None or self._rendered_model[i] is not model:
            errors = self.errors
            if errors is not None and self.errors_share < 1.0 and self._camera_rng.random() >= self.errors_share:
                errors = None
            self.with_errors[i] = errors is not None
            self._renderers[i] = DepthRenderer(self.env.profile.camera, model, self.card.depth.source_width,
                                               self.card.depth.source_height, seed=self._seed * 7919 + i,
                                               errors=errors, grid_caster=True)  # fmt: skip
            self._rendered_model[i] = model
        return self._renderers[i]

    def start_frames(self) -> None:
        """Start rendering the frames that are due now: their rays are cast on the renderer pool while the caller
        does other work (nothing may step the environment before `observe` takes them)."""
        k = self.env.kinematics
        now = self.env.episode_time_s
        due = np.flatnonzero(now + 1e-9 >= self._next_frame)
        renderers = [self._renderer(int(i)) for i in due]
        self._pending = (due, now[due], self.batch.submit(renderers, k["pos"][due], k["rot"][due]))

    def observe(self, obs: np.ndarray) -> None:
        """Push o_t (N, 45) and take the frames that are due (started by `start_frames`, else rendered here);
        fills `history`, `depth`, `changed` (a new frame entered the stack) and `stale` (the stack is older than
        the card allows). Blocks until the frames are done."""
        if self._pending is None:
            self.start_frames()
        assert self._pending is not None
        due, stamps, pending = self._pending
        self._pending = None
        now = self.env.episode_time_s
        self.frames = [None] * self.env.num_envs
        for i, frame in zip(due, pending.frames(stamps)):
            self.frames[i] = frame
            self._next_frame[i] = now[i] + self.period_s
        for i in range(self.env.num_envs):
            frame = self.frames[i]
            din = self.stacks[i].update(frame, float(now[i]))
            if din.changed:  # (the stack's array moves only then: copying every robot's was 20 MB a step)
                self.depth[i] = din.array[0]
            self.changed[i] = din.changed
            self.stale[i] = din.stale
            self.history[i] = self.histories[i].push(obs[i])[0]

    def targets(self) -> dict[str, np.ndarray]:
        """The estimator heads' ground truth for the current state (see the module docstring)."""
        env, hm = self.env, self.card.height_map
        assert hm is not None
        k = env.kinematics
        feet = env.feet_world()  # (N, 4, 3)
        ground = env.terrain_height(feet[..., :2])
        clearance = feet[..., 2] - env.foot_radius[:, None] - ground
        return {
            "v_hat": k["lin_vel"].astype(np.float32),
            "foot_clearance": clearance[:, self.foot_order].astype(np.float32),
            "height_map": env.height_map(hm),
        }
