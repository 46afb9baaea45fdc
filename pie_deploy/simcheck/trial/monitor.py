"""How a trial ends: `TrialMonitor` (phase progress and the termination rules, pure bookkeeping) and
`TrialObserver` (fed every control period by the controller: ground truth, metrics, trajectory, estimator
errors), then `trial_result` from what they saw.

Termination reasons: ``fall_attitude`` (|roll| or |pitch| above the spec's limits), ``fall_height`` (base below the
minimum height above the lowest terrain under the torso's length), ``body_collision`` (a link the suite terminates
on, by default the base, touches the terrain; other links' contacts are counted by `ContactCounter`),
``off_track`` (the base beyond a track's width: beside the obstacles, it is walking around them),
``stuck`` (under ``stuck_distance_m`` of forward progress within ``stuck_window_s`` while commanded forward),
``safety`` (the controller's guard left the policy for another reason), ``timeout`` (a phase's time limit ran out
before its goal), ``completed`` (every phase met its goal).
"""

from __future__ import annotations

from typing import Any

from hal.geometry import torso_line_xy
from pie_deploy.simcheck.trial.results import ErrorStats, PhaseResult, TrialResult
from pie_deploy.simcheck.trial.spec import CONTACT_LINKS, HOLD_MAX_WZ, Phase, TrialSpec, trial_id
from pie_deploy.simcheck.trial.terrain import Track
from pie_deploy.simcheck.trial.tracking import TrackingStats

#: Trajectory summary sampling period (s, simulated time).
TRAJECTORY_DT_S = 0.1


#: Words in a leg body's name -> its link (the project's model names them ``FL_HIP``, ``FL_THIGH``, ``FL_SHANK``;
#: other Lite3 models use ``calf`` and the like for the shank).
LINK_WORDS = (("hip", ("hip",)), ("thigh", ("thigh", "upper")), ("shank", ("shank", "calf", "shin", "lower", "foot")))


def contact_link(body: str) -> str:
    """The link a robot body belongs to (of `CONTACT_LINKS`): ``FL_THIGH`` -> ``thigh``, ``FL_calf`` ->
    ``shank``; the torso and anything fixed to it that is not a leg (a head, a camera mount) -> ``base``."""
    name = body.lower()
    return next((link for link, words in LINK_WORDS if any(w in name for w in words)), "base")


class ContactCounter:
    """Terrain contacts of the robot's links other than the feet, per trial.

    A contact counts once when it begins (a body that was not touching the terrain in the previous control period
    touches it now), so a shank resting on an edge for a second is one contact, not fifty. `update` returns
    True while a link in ``terminate_on`` touches the terrain.
    """

    def __init__(self, terminate_on: tuple[str, ...]) -> None:
        self.terminate_on = frozenset(terminate_on)
        self.counts = dict.fromkeys(CONTACT_LINKS, 0)
        self._touching: frozenset[str] = frozenset()

    def update(self, bodies: tuple[str, ...]) -> bool:
        now = frozenset(bodies)
        for body in now - self._touching:
            self.counts[contact_link(body)] += 1
        self._touching = now
        return any(contact_link(body) in self.terminate_on for body in now)

    def metrics(self, distance_m: float) -> dict[str, float]:
        """``contacts_<link>`` (count) and ``contacts_<link>_per_m`` (per metre of forward progress; NaN below
        `MIN_RATE_DISTANCE_M`, where a rate says nothing)."""
        out: dict[str, float] = {}
        for link, n in self.counts.items():
            out[f"contacts_{link}"] = float(n)
            out[f"contacts_{link}_per_m"] = (
                round(n / distance_m, 6) if distance_m >= MIN_RATE_DISTANCE_M else float("nan")
            )
        return out


#: Forward progress (m) below which a trial's contacts per metre are not given.
MIN_RATE_DISTANCE_M = 0.1


class TrialMonitor:
    """Follows a trial's phases and decides when it ends, from the simulator's ground truth once per period.

    Pure bookkeeping (no simulator here), so the rules are testable on their own. Call `start` when the
    policy takes over, then `update` every control period until it returns True; the outcome is then in
    `reason`, `phase_results` and `terminated_level`.
    """

    def __init__(
        self,
        spec: TrialSpec,
        *,
        finish_x: float = float("inf"),
        level_starts: list[float] | None = None,
        attitude_cutoff_deg: tuple[float, float] | None = None,
    ):
        self.spec = spec
        if attitude_cutoff_deg is None:  # the built-in profile's guard cutoff
            from pie_deploy.config.profile import load_profile

            safety = load_profile().safety
            attitude_cutoff_deg = (safety.max_roll_deg, safety.max_pitch_deg)
        term = spec.termination
        #: Fall-by-attitude thresholds (deg): the spec's, else the guard's cutoff.
        self.max_roll_deg = attitude_cutoff_deg[0] if term.max_roll_deg is None else term.max_roll_deg
        self.max_pitch_deg = attitude_cutoff_deg[1] if term.max_pitch_deg is None else term.max_pitch_deg
        self.finish_x = finish_x
        #: World x where each level begins (column trials), ascending.
        self.level_starts = list(level_starts or [])
        self.phase_index = 0
        self.phase_results: list[PhaseResult] = []
        self.reason: str | None = None
        self.done = False
        self._phase_t0 = 0.0
        self._phase_x0 = 0.0
        self._t = 0.0
        self._x = 0.0
        self._window: list[tuple[float, float]] = []
        self._window_head = 0

    @property
    def phase(self) -> Phase:
        return self.spec.phases[min(self.phase_index, len(self.spec.phases) - 1)]

    @property
    def command(self) -> tuple[float, float, float]:
        return self.phase.command

    def start(self, t: float, x: float) -> None:
        self._begin_phase(t, x)

    def _begin_phase(self, t: float, x: float) -> None:
        self._phase_t0, self._phase_x0 = t, x
        self._window = [(t, x)]
        self._window_head = 0

    def _end_phase(self, success: bool, reason: str) -> None:
        self.phase_results.append(
            PhaseResult(self.phase.name, success, reason, self._t - self._phase_t0, self._x - self._phase_x0)
        )
        if not success:
            self.reason, self.done = reason, True
            return
        self.phase_index += 1
        if self.phase_index >= len(self.spec.phases):
            self.reason, self.done = "completed", True
        else:
            self._begin_phase(self._t, self._x)

    def fall_reason(self, rpy: Any, height_above_terrain: float, body_collision: bool) -> str | None:
        """The termination reason these readings call for, or None (rpy in rad, height in m)."""
        import math

        term = self.spec.termination
        if abs(math.degrees(rpy[0])) > self.max_roll_deg or abs(math.degrees(rpy[1])) > self.max_pitch_deg:
            return "fall_attitude"
        if height_above_terrain < term.min_base_height_m:
            return "fall_height"
        if term.body_collision and body_collision:
            return "body_collision"
        return None

    def update(
        self,
        t: float,
        x: float,
        rpy: Any,
        height_above_terrain: float,
        body_collision: bool = False,
        safety_reason: str | None = None,
        safety_fault: str | None = None,
        off_track: bool = False,
    ) -> bool:
        """Advance to simulated time ``t`` with base world x ``x``; True once the trial has ended. A guard fault
        ``attitude`` is a fall by attitude (the same cutoff), any other damping ends it as ``safety``; ``off_track``:
        the base is beyond the track's width."""
        if self.done:
            return True
        self._t, self._x = t, x
        reason = self.fall_reason(rpy, height_above_terrain, body_collision)
        if reason is None and off_track:
            reason = "off_track"
        if reason is None and safety_reason:
            reason = "fall_attitude" if safety_fault == "attitude" else "safety"
        if reason is not None:
            self._end_phase(False, reason)
            return True
        phase = self.phase
        elapsed = t - self._phase_t0
        reached = (phase.goal == "distance" and x - self._phase_x0 >= phase.distance_m) or (
            phase.goal == "finish" and x >= self.finish_x
        )
        if reached:
            self._end_phase(True, "completed")
        elif elapsed >= phase.duration_s - 1e-9:
            if phase.goal == "survive":
                self._end_phase(True, "completed")
            else:
                self._end_phase(False, "timeout")
        elif phase.goal != "survive" and phase.command[0] > 0.05 and self._stuck(t, x):
            self._end_phase(False, "stuck")
        return self.done

    def _stuck(self, t: float, x: float) -> bool:
        """No more than ``stuck_distance_m`` of forward progress over the last ``stuck_window_s``."""
        term = self.spec.termination
        self._window.append((t, x))
        # Oldest sample still inside the window (the list only grows within a phase; a head index keeps it cheap).
        while (
            self._window_head + 1 < len(self._window)
            and self._window[self._window_head + 1][0] <= t - term.stuck_window_s
        ):
            self._window_head += 1
        t_old, x_old = self._window[self._window_head]
        return t - t_old >= term.stuck_window_s - 1e-9 and x - x_old < term.stuck_distance_m

    def terminated_level(self) -> int | None:
        """Column trials: the level the base was on when the trial ended (the last level when it finished)."""
        if not self.spec.terrain.column or not self.level_starts:
            return None
        if self.reason == "completed":
            return len(self.level_starts)
        level = sum(1 for start in self.level_starts if self._x >= start)
        return max(1, min(level, len(self.level_starts)))


#: Estimates compared with the simulator's truth.
_COMPARED = ("v_hat", "foot_clearance", "height_map")
#: Periods of estimates compared at once at a trial's end (bounds the arrays: a height map is ~200 values a period).
_BATCH_PERIODS = 256


class TrialObserver:
    """Per control period: phase progress and termination (`TrialMonitor`), metrics, the trajectory and
    the estimator errors against the simulator's ground truth. Estimates made from the state read at the start of
    a period are compared with the truth at that time (the previous period's post-step truth)."""

    def __init__(self, spec: TrialSpec, card: Any, robot: Any, track: Track) -> None:
        import numpy as np

        self.spec, self.card, self.robot, self.track = spec, card, robot, track
        cutoff = (robot.profile.safety.max_roll_deg, robot.profile.safety.max_pitch_deg)
        self.monitor = TrialMonitor(
            spec, finish_x=track.finish_x, level_starts=track.level_starts, attitude_cutoff_deg=cutoff
        )
        self.started = False
        self.t0 = 0.0
        self.x0 = 0.0
        self.traj: dict[str, list[float]] = {k: [] for k in ("t", "x", "y", "z", "roll", "pitch", "yaw")}
        self.traj_every = max(1, round(TRAJECTORY_DT_S / card.control.period_s))
        self.estimates: dict[str, ErrorStats] = {name: ErrorStats() for name in card.io.estimates}
        self._kept: dict[str, list[tuple[Any, Any]]] = {name: [] for name in _COMPARED if name in card.io.estimates}
        self.prev_truth: Any = None
        self.max_roll = self.max_pitch = self.max_torque = 0.0
        self._torques: list[Any] = []
        self.min_height = float("inf")
        self.vx_err_sq = 0.0
        self.vx_n = 0
        self.policy_steps = 0
        hm = card.height_map
        self.grid = hm.points() if hm is not None and "height_map" in card.io.estimates else None
        # the grid's x and y columns, contiguous, for true_height_map (the same values as hm.world_points uses)
        self._grid_x = None if self.grid is None else self.grid[:, 0].copy()
        self._grid_y = None if self.grid is None else self.grid[:, 1].copy()
        legs = [name.split("_")[0] for name in card.joint_names[::3]]
        sdk_legs = ["FL", "FR", "HL", "HR"]
        self.foot_order = np.array([sdk_legs.index(leg) for leg in legs]) if sorted(legs) == sorted(sdk_legs) else None
        self.settle_end = spec.settle_s
        # A track's obstacles span its width (flat ground beyond): a base beyond it walks around them
        terrain = robot.terrain
        self.half_width = terrain.width / 2 if terrain is not None and terrain.segments else float("inf")
        self.safety_detail = ""
        term = spec.termination
        self.contacts = ContactCounter(term.terminate_on if term.body_collision else ())
        self.tracking = TrackingStats()
        self.tau_limit = np.abs(robot.model.actuator_forcerange[:12, 1]).copy()  # with the drawn motor strength

    @property
    def command(self) -> tuple[float, float, float]:
        if not self.started or self.robot.clock.now() - self.t0 < self.settle_end:
            return (0.0, 0.0, 0.0)
        command = self.monitor.command
        gain = self.monitor.phase.heading_gain
        if gain and self.prev_truth is not None:  # the phase holds the track's heading (Phase.heading_gain)
            hold = min(max(-gain * float(self.prev_truth.rpy[2]), -HOLD_MAX_WZ), HOLD_MAX_WZ)
            command = (command[0], command[1], command[2] + hold)
        return command

    def base_heights(self, truth: Any) -> tuple[float, float]:
        """(base height above the terrain under its centre (the tracking's mean height), above the lowest terrain
        under the torso's length (the fall by height: `hal.geometry.torso_line_xy`)), m."""
        z = float(truth.base_pos[2])
        if self.robot.terrain is None:
            return z, z
        under = self.robot.terrain_heights(torso_line_xy(truth.base_pos[:2], float(truth.rpy[2]))).tolist()
        return z - under[1], z - min(under)

    def true_height_map(self, truth: Any) -> Any:
        """The card's height-map grid around the base (yaw frame), in metres: clip(base_z - offset - h, +-clip)."""
        hm = self.card.height_map
        if self._grid_x is None:
            pts = hm.world_points(truth.base_pos[:2], float(truth.rpy[2]))
            return hm.metres(truth.base_pos[2], self.robot.terrain_heights(pts))
        return self._true_height_maps([truth])[0]  # hm.world_points and hm.metres with the grid computed once

    def observe(self, record: Any) -> None:
        import math


        truth = record.ground_truth
        if truth is None:
            return
        mode = getattr(record.mode, "value", record.mode)
        t = float(truth.time)
        if not self.started:
            if mode != "POLICY":
                self.prev_truth = truth
                return
            self.started, self.t0, self.x0 = True, t - self.card.control.period_s, float(truth.base_pos[0])
            self.monitor.start(self.t0 + self.settle_end, self.x0)
        # estimator errors against the truth when the state was read
        if record.action is not None:
            self.policy_steps += 1
        if record.estimates and self.prev_truth is not None:
            self._keep_estimates(record.estimates, self.prev_truth)
        self.prev_truth = truth
        # Python floats from here on: the same IEEE arithmetic as on numpy scalars, without their per-operation cost
        rpy = truth.rpy.tolist()
        base = truth.base_pos.tolist()
        height, clearance = self.base_heights(truth)
        self.max_roll = max(self.max_roll, abs(math.degrees(rpy[0])))
        self.max_pitch = max(self.max_pitch, abs(math.degrees(rpy[1])))
        self._torques.append(truth.tau)  # a fresh array each period: its peak is taken at the end (`peak_torque`)
        self.min_height = min(self.min_height, height)
        command = None if record.velocity_command is None else record.velocity_command.tolist()
        if command is not None and command[0] > 0:
            self.vx_err_sq += (float(truth.lin_vel_body[0]) - command[0]) ** 2
            self.vx_n += 1
        if record.index % self.traj_every == 0:
            for key, value in zip(self.traj, (t - self.t0, *base, *rpy)):
                self.traj[key].append(round(float(value), 6))
        terminal_contact = self.contacts.update(truth.contacts)
        if t - self.t0 < self.settle_end - 1e-9:
            return
        if mode == "POLICY" and record.velocity_command is not None:
            guard = record.safety
            self.tracking.add(
                dt=self.card.control.period_s,
                command=command,
                lin_vel_body=truth.lin_vel_body.tolist(),
                yaw_rate=float(truth.ang_vel_body[2]),
                yaw=rpy[2],
                base_height=height,
                foot_pos=truth.foot_pos,
                foot_clearance=truth.foot_clearance,
                clipped=(guard.clipped_step, guard.clipped_limit, guard.clipped_torque),
                tau=truth.tau,
                tau_limit=self.tau_limit,
            )
        safety, fault = None, None
        if mode in ("DAMP", "RELEASE"):
            self.safety_detail = record.mode_reason
            safety = record.mode_reason or "damping"
            fault = getattr(record.safety, "fault", None)
            fault = getattr(fault, "value", fault)
        self.monitor.update(t, base[0], rpy, clearance, terminal_contact, safety, fault, abs(base[1]) > self.half_width)

    def _keep_estimates(self, estimates: dict[str, Any], truth: Any) -> None:
        """This period's compared estimates with the truth they are compared to, kept for `estimate_errors` (at
        the trial's end, many periods at once: compared period by period they cost a PIE trial more than its guard).
        Both are the period's own arrays (the policy step's copies, a fresh ground truth), so holding them is safe."""
        kept = self._kept
        value = estimates.get("v_hat")
        if value is not None and value.size >= 3:
            kept["v_hat"].append((value, truth.lin_vel_body))
        value = estimates.get("foot_clearance")
        if value is not None and value.size == 4 and self.foot_order is not None:
            kept["foot_clearance"].append((value, truth.foot_clearance))
        value = estimates.get("height_map")
        if value is not None and self.grid is not None and value.size == len(self.grid):
            kept["height_map"].append((value, truth))

    def peak_torque(self) -> float:
        """The largest |torque| of any joint in any period seen so far (N m). A period with a NaN torque is left
        out, as Python's max() of the running peak and that period's NaN peak leaves it out."""
        import numpy as np

        if self._torques:
            peaks = np.abs(np.array(self._torques)).max(axis=1)  # per period, NaN where any joint's is
            peak = self.max_torque
            for value in peaks.tolist():
                peak = max(peak, value)
            self.max_torque = peak
            self._torques.clear()
        return self.max_torque

    def estimate_errors(self) -> dict[str, ErrorStats]:
        """The estimator errors of the periods seen so far, by estimate (adds what `_keep_estimates` kept)."""
        for name, kept in self._kept.items():
            for start in range(0, len(kept), _BATCH_PERIODS):
                self._add_errors(name, kept[start : start + _BATCH_PERIODS])
            kept.clear()
        return self.estimates

    def _add_errors(self, name: str, kept: list[tuple[Any, Any]]) -> None:
        """Estimate - truth for a batch of periods, each period's error added in order (`ErrorStats.add_rows`).
        Element by element the arithmetic of one period at a time: estimates in float64, v_hat's first three
        values against the body-frame velocity, the foot clearances in the model's foot order, the height map
        in metres (the network's value over the card's scale) against the grid around each period's base."""
        import numpy as np

        estimate = np.array([value.ravel() for value, _ in kept], dtype=np.float64)
        if name == "v_hat":
            error = estimate[:, :3] - np.array([truth for _, truth in kept])
        elif name == "foot_clearance":
            error = estimate - np.array([truth for _, truth in kept])[:, self.foot_order]
        else:
            error = estimate / self.card.height_map.scale - self._true_height_maps([truth for _, truth in kept])
        self.estimates[name].add_rows(error)

    def _true_height_maps(self, truths: list[Any]) -> Any:
        """`true_height_map` of each truth, (periods, grid points): hm.world_points with the grid computed once, then
        hm.metres with minimum(maximum()) for np.clip (the same values, element by element)."""
        import numpy as np

        hm = self.card.height_map
        yaw = [float(truth.rpy[2]) for truth in truths]
        c = np.array([np.cos(v) for v in yaw])[:, None]  # per period, as true_height_map takes them
        s = np.array([np.sin(v) for v in yaw])[:, None]
        base = np.array([truth.base_pos for truth in truths])
        gx, gy = self._grid_x, self._grid_y
        x = gx * c - gy * s + base[:, 0:1]
        y = gx * s + gy * c + base[:, 1:2]
        terrain = self.robot.terrain
        heights = np.zeros(x.shape) if terrain is None else terrain.height_at(x, y)
        return np.minimum(np.maximum((base[:, 2:3] - hm.offset) - heights, -hm.clip), hm.clip)

    def done(self, record: Any) -> bool:
        return self.monitor.done


class PhaseCommand:
    """The controller's command source during a trial: the current phase's command."""

    def __init__(self, observer: TrialObserver) -> None:
        self.observer = observer

    def command(self, t: float) -> Any:
        import numpy as np

        return np.asarray(self.observer.command, dtype=np.float64)


def trial_result(spec: TrialSpec, w: TrialObserver, robot: Any, wall_s: float) -> TrialResult:
    mon = w.monitor
    if not mon.done:  # the controller stopped before the monitor decided (never started, or ran out of time)
        mon.reason, mon.done = ("safety" if w.safety_detail else "timeout"), True
        if len(mon.phase_results) < len(spec.phases):
            mon.phase_results.append(PhaseResult(mon.phase.name, False, mon.reason, 0.0, 0.0))
    reason = mon.reason or "timeout"
    traj = w.traj
    distance = (traj["x"][-1] - w.x0) if traj["x"] else 0.0
    elapsed = (traj["t"][-1]) if traj["t"] else 0.0
    metrics = {
        "distance_m": round(distance, 6),
        "mean_vx": round(distance / elapsed, 6) if elapsed > 0 else 0.0,
        "vx_rmse": round((w.vx_err_sq / w.vx_n) ** 0.5, 6) if w.vx_n else float("nan"),
        "max_roll_deg": round(w.max_roll, 4),
        "max_pitch_deg": round(w.max_pitch, 4),
        "max_torque_nm": round(w.peak_torque(), 4),
        "min_base_height_m": round(w.min_height, 6) if w.min_height != float("inf") else float("nan"),
        "policy_steps": float(w.policy_steps),
        **w.contacts.metrics(distance),
        **w.tracking.figures(),
    }
    return TrialResult(
        trial_id=trial_id(spec),
        spec=spec,
        outcome="success" if reason == "completed" else "fail",
        reason=reason,
        phase=mon.phase_results[-1].name if mon.phase_results else spec.phases[0].name,
        sim_time_s=round(float(robot.clock.now()), 6),
        phases=mon.phase_results,
        terminated_level=mon.terminated_level(),
        metrics=metrics,
        estimates={k: v for k, v in w.estimate_errors().items() if v.n},
        trajectory=traj,
        detail=w.safety_detail,
        wall_s=wall_s,
    )
