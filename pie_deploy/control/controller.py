"""The controller: the state machine that wires bus, camera, policy, observation, depth, guard and command source.

Modes::

    CONNECT -> WAIT_STATE -> STAND_UP -> POLICY -> DAMP -> RELEASE
                  ^                                 |
                  +------------ operator reset -----+

* ``CONNECT``: ``bus.connect()`` and ``camera.connect()`` (each blocks for its own timeout and raises
  `UserError` when nothing arrives). Nothing is sent.
* ``WAIT_STATE``: until the state is fresh and finite, the IMU is not all zero, every joint reads inside its range
  and the attitude is inside the cutoff, the robot is at rest (every joint slower than ``rest_speed_rad_s``
  for ``rest_periods`` periods; when stand-up is skipped, instead, the policy's depth is fresh) and the state has
  been fresh without a break for ``safety.fresh_state_s`` (0.5 s). Sends damping (kp 0), which moves nothing.
  A gap in the state stream or a stall of this program's sender here is a *hiccup*, not a fault: nothing has
  moved, so control is re-taken from damping, a warning goes to the log and the status line
  (`Controller.warnings`) and the fresh-state clock restarts. Times out with a one-line
  `UserError` naming what failed.
* ``STAND_UP``: smooth spline from the measured pose to a crouch (leg IK at ``profile.stand.crouch_height``) over
  ``crouch_duration_s``, then to the policy's stand pose over ``rise_duration_s``, at the profile's stand gains;
  then holds. Automatic mode goes on to ``POLICY`` by itself; otherwise an operator ``START_POLICY`` does.
* ``POLICY``: the card's gains and rate: o_t -> history -> policy (+ depth stack) -> target
  ``stand + clip(action) * scale`` (policy order, mapped to SDK order by name) -> guard -> send.
* ``DAMP``: kp 0, the profile's damping kd. Entered on any guard fault (latched: an operator ``RESET`` is needed),
  an operator stop or e-stop. ``auto_release_s`` (if set) releases after that long in damping.
* ``RELEASE``: damping at the release kd, ``bus.disconnect()`` (the Lite3 bus waits and hands control back), done.

Every period runs the same code whatever the bus: read state, operator events, depth, mode logic, guard, send, and
a `StepRecord` handed to each observer (callables; the recorder's ``observe`` queues without blocking).
Every mode change is a `Transition` in `Controller.transitions` and a log line with its reason.

Programmatic use (what ``sim-check`` does)::

    ctrl = Controller(bus, camera, policy, profile, bus.clock, ConstantCommand(0.5), observers=[rec.observe])
    summary = ctrl.run(duration_s=10.0)        # connect, run 500 periods, release; lockstep in simulation

or ``with ctrl: ctrl.step()`` period by period (``with`` connects and always releases).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterable, Sequence
from types import TracebackType

import numpy as np

from hal.base import DepthCamera, JointBus
from hal.clock import Clock
from hal.types import JointCommand, RobotState
from pie_deploy.config.profile import RobotProfile
from pie_deploy.control.depth import DepthInput
from pie_deploy.control.inputs.operator import OperatorEvent, OperatorInput
from pie_deploy.control.inputs.velocity import CommandSource, ConstantCommand
from pie_deploy.control.loop import RateLoop
from pie_deploy.control.modes import Mode, Observer, PeriodTimings, RunSummary, SafetyEvent, StepRecord, Transition
from pie_deploy.control.policy_step import PolicyStep
from pie_deploy.control.safety import (
    DepthStatus,
    Fault,
    GuardLimits,
    GuardResult,
    SafetyLatch,
    check_action,
    check_faults,
    damping_command,
    guard,
    not_at_rest,
    overspeed_counts,
)
from pie_deploy.control.standup import StandUp
from pie_deploy.control.supervision import LinkSupervisor
from pie_deploy.errors import UserError
from pie_deploy.policy.protocol import Policy

log = logging.getLogger("pie_deploy.control.controller")

#: How long the status line shows the last warning (s).
WARNING_SHOWN_S = 5.0


class Controller:
    """See the module docstring. ``policy`` is a `Policy` (the onnxruntime
    `PolicyRunner`, or anything with its ``card``, ``uses_depth``, ``reset()`` and
    ``step(proprio, depth, depth_changed)``) or None (stand only).

    Options: ``dry_run`` computes everything and sends only damping; ``auto`` goes STAND_UP -> POLICY without an
    operator; ``skip_stand_up`` goes WAIT_STATE -> POLICY (robot spawned standing); ``operator`` supplies
    events; ``auto_release_s`` releases after that long in DAMP; ``record_ground_truth`` adds the simulator's
    ``bus.ground_truth()`` to every record; ``rt_priority``/``cpus`` ask for real-time scheduling;
    ``wait_state_timeout_s`` bounds WAIT_STATE (default: the profile's ``safety.wait_state_timeout_s``).
    """

    def __init__(
        self,
        bus: JointBus,
        camera: DepthCamera | None,
        policy: Policy | None,
        profile: RobotProfile,
        clock: Clock,
        command_source: CommandSource | None = None,
        *,
        observers: Iterable[Observer] = (),
        dry_run: bool = False,
        auto: bool = True,
        skip_stand_up: bool = False,
        operator: OperatorInput | None = None,
        auto_release_s: float | None = None,
        record_ground_truth: bool = False,
        period_s: float | None = None,
        rt_priority: int | None = None,
        cpus: set[int] | None = None,
        wait_state_timeout_s: float | None = None,
    ) -> None:
        self.bus, self.camera, self.policy, self.profile, self.clock = bus, camera, policy, profile, clock
        self.command_source: CommandSource = command_source or ConstantCommand()
        self.observers: list[Observer] = list(observers)
        self.dry_run, self.auto, self.skip_stand_up = dry_run, auto, skip_stand_up
        self.operator = operator
        self.auto_release_s = auto_release_s
        self.record_ground_truth = record_ground_truth and hasattr(bus, "ground_truth")
        self.wait_state_timeout_s = (
            profile.safety.wait_state_timeout_s if wait_state_timeout_s is None else float(wait_state_timeout_s)
        )
        self.card = getattr(policy, "card", None)

        # ---- validate everything before anything can move ----
        if self.card is not None:
            period = self.card.control.period_s
            if period_s is not None and abs(period_s - period) > 1e-9:
                raise UserError(f"period {period_s} s differs from the policy card's {period} s")
        else:
            period = period_s if period_s is not None else profile.stand.control_period_s
        self.period_s = period
        bus_dt = getattr(bus, "control_dt", None)
        if isinstance(bus_dt, float) and abs(bus_dt - period) > 1e-6:
            raise UserError(f"the simulated robot steps {bus_dt} s per command, the controller runs at {period} s")
        card_step = self.card.control.max_target_step if self.card is not None else None
        travel_check = self.card is not None and self.card.guard is not None and self.card.guard.travel_check
        self.limits = GuardLimits.from_profile(profile, period, card_step, travel_check)
        self._stand_sdk = profile.stand.pose_array
        self._depth_spec = None
        self._policy_step: PolicyStep | None = None
        if self.card is not None:
            assert policy is not None
            self._policy_step = PolicyStep(policy, self.card, profile, self.limits)
            self._stand_sdk = self._policy_step.stand_sdk
            self._depth_spec = self.card.depth if getattr(policy, "uses_depth", self.card.depth is not None) else None
            if self._depth_spec is not None and camera is None:
                raise UserError(f"policy {self.card.name!r} needs a depth camera and none was given")
        self._stack = None
        if self._depth_spec is not None:
            from pie_deploy.control.depth import DepthStack

            self._stack = DepthStack(self._depth_spec)

        self.loop = RateLoop(clock, period, rt_priority=rt_priority, cpus=cpus)
        self.latch = SafetyLatch()
        self.transitions: list[Transition] = []
        self.mode = Mode.CONNECT
        self.mode_reason = "start"
        self.finished = False
        self.last_record: StepRecord | None = None
        self.policy_steps = 0
        self._periods = 0
        self._t_start = math.nan
        self._t_mode = math.nan
        self._t_policy = math.nan
        self._prev_target: np.ndarray | None = None
        self._stand: StandUp | None = None
        #: The command -> state round trip measured at the stand-up (s), None until measured.
        self.round_trip_s: float | None = None
        self._supervisor = LinkSupervisor(profile.safety, self.limits.torque)
        self._in_force: JointCommand | None = None  # the command the robot should be executing now
        self._overspeed: np.ndarray | None = None  # consecutive over-speed samples per joint
        #: Every loss of control during the run (reasons); each ends the run after the safety hold.
        self.control_losses: list[str] = []
        self._end_at: float | None = None
        self._last_frame_index: int | None = None
        self._depth_stale = self._depth_spec is not None  # until the first frame arrives
        self._depth_copy: np.ndarray | None = None  # the records' copy of the depth stack, renewed when it changes
        self._prefetch_due = False  # a frame was taken since the last depth prefetch (see `step`, after the send)
        self._wait_problem = "no state yet"
        self._rest_periods = 0  # consecutive WAIT_STATE periods with every joint at rest
        self._fresh_since = math.nan  # WAIT_STATE: since when every period's state was fresh, no hiccup between
        #: Hiccups before the stand-up (a state gap or a stall of our sender while damping): warnings, not faults.
        self.warnings: list[str] = []
        self._last_warning: tuple[float, str] | None = None
        self._loop_entered = False

    # ---- lifecycle ----------------------------------------------------------------------------------------

    def _set_mode(self, mode: Mode, reason: str, stamp: float) -> None:
        if mode == self.mode:
            return
        self.transitions.append(Transition(stamp, self.mode, mode, reason))
        log.info("%s -> %s: %s", self.mode.value, mode.value, reason)
        self.mode, self.mode_reason, self._t_mode = mode, reason, stamp
        if mode == Mode.STAND_UP:
            self._stand = StandUp(self.profile, self.limits, self._stand_sdk, probe=not self.dry_run)
        elif mode == Mode.POLICY:
            self._enter_policy(stamp)
        elif mode == Mode.WAIT_STATE:
            self._rest_periods = 0
            self._fresh_since = math.nan

    def connect(self) -> None:
        """CONNECT: open the bus and the camera (each raises a one-line UserError when nothing arrives)."""
        if self.mode != Mode.CONNECT:
            return
        self.bus.connect()
        if self.camera is not None:
            try:
                self.camera.connect()
            except BaseException:
                self.bus.disconnect()
                raise
        now = self.clock.now()
        self._t_start = now
        self._set_mode(Mode.WAIT_STATE, "link up", now)

    def __enter__(self) -> Controller:
        # Real-time priority and CPU pinning first: the bus's receiver and sender threads start in connect() and
        # inherit them. (Left at normal priority on a busy machine they went unscheduled for 40-200 ms while the
        # loop ran on time, and the guard rightly damped on stale state.)
        self.loop.__enter__()
        self._loop_entered = True
        try:
            self.connect()
        except BaseException:
            self._loop_entered = False
            self.loop.__exit__(None, None, None)
            raise
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        reason = "run ended" if exc is None else f"{type(exc).__name__}: {exc}"
        try:
            self.shutdown(reason)
        finally:
            if self._loop_entered:
                self._loop_entered = False
                self.loop.__exit__(exc_type, exc, tb)

    def run(self, duration_s: float | None = None, *, stop: Callable[[StepRecord], bool] | None = None) -> RunSummary:
        """Connect, run periods until ``duration_s`` of controller-clock time (None: until released or ``stop``
        returns True for a record), then release. Ctrl-C releases the robot the same way."""
        n_periods = None if duration_s is None else max(1, round(duration_s / self.period_s))
        with self:
            try:
                while not self.finished:
                    record = self.step()
                    if n_periods is not None and self._periods >= n_periods:
                        break
                    if stop is not None and stop(record):
                        break
            except KeyboardInterrupt:
                self.shutdown("interrupted (Ctrl-C)")
        return self.summary()

    def summary(self) -> RunSummary:
        return RunSummary(
            periods=self._periods,
            policy_steps=self.policy_steps,
            final_mode=self.mode,
            transitions=tuple(self.transitions),
            timing=self.loop.stats.summary(),
            fault=self.latch.fault,
            fault_reason=self.latch.reason,
            control_losses=tuple(self.control_losses),
            round_trip_s=self.round_trip_s,
            warnings=tuple(self.warnings),
        )

    def request(self, event: OperatorEvent | str) -> None:
        """Apply an operator event now (as if typed)."""
        self._on_event(OperatorEvent(event), self.clock.now())

    def shutdown(self, reason: str = "shutdown") -> None:
        """DAMP -> RELEASE: one damping command at the release kd, then ``bus.disconnect()`` and the camera's.
        Idempotent; safe after an exception anywhere."""
        if self.finished:
            return
        self.finished = True
        now = self.clock.now()
        n_transitions = len(self.transitions)
        try:
            if self.mode != Mode.CONNECT:
                if self.mode not in (Mode.DAMP, Mode.RELEASE):
                    self._set_mode(Mode.DAMP, reason, now)
                self._set_mode(Mode.RELEASE, reason, now)
                state = self.bus.read_state()
                cmd = damping_command(self.limits, state, now, kd=self.profile.damping.release_kd)
                self.bus.send(cmd)
                self._emit(
                    StepRecord(
                        now,
                        self._periods,
                        self.mode,
                        reason,
                        state.copy(),
                        cmd,
                        GuardResult(cmd, None, reason, True),
                        [],
                        PeriodTimings(),
                        transitions=self.transitions[n_transitions:],
                    )
                )
        finally:
            try:
                self.bus.disconnect()
            finally:
                if self.camera is not None:
                    self.camera.disconnect()

    # ---- one period ---------------------------------------------------------------------------------------
    #
    #   hal JointBus.read_state() ---------> RobotState (SDK order, SI units, stamp on the controller clock)
    #      |                                     |
    #      |   operator events, link check       |   hal DepthCamera.latest() -> DepthFrame (z16, 10 Hz)
    #      v                                     v            |
    #   mode logic (WAIT_STATE/STAND_UP/POLICY/DAMP)   DepthStack.update() -> DepthInput (1, H2, H, W), changed, age
    #      |                                                   |
    #      |  POLICY (PolicyStep): ObservationBuilder.build(state, cmd, last_action) -> o_t -> ProprioHistory
    #      |          Policy.step(history, depth, changed) -> action (12,) policy order + estimates
    #      |          q_target = stand + clip(action) * scale, to SDK order by name
    #      |  STAND_UP: StandUp spline target at the stand gains
    #      v
    #   safety.guard(limits, state, q_target, kp, kd, previous target, depth age) -> JointCommand or damping
    #      |
    #   hal JointBus.send(command) ---------> the robot (the sender thread streams it at the link's rate)
    #      |
    #   StepRecord -> observers (recorder, live view: background threads, never block this loop)

    def step(self) -> StepRecord:
        """Run one control period (blocks until its deadline on the controller clock) and return its record."""
        if self.finished:
            raise RuntimeError("the controller has released the robot")
        if self.mode == Mode.CONNECT:
            self.connect()
        stamp = self.loop.tick()
        n_transitions = len(self.transitions)
        timings = PeriodTimings(period_error_s=self.loop.period_error_s)
        t = time.perf_counter()
        now = self.clock.now()
        state = self.bus.read_state()
        t, timings.read_s = _lap(t)

        if self.operator is not None:
            for event in self.operator.poll(now - self._t_start):
                self._on_event(event, now)
                if self.finished:
                    break
        if self.finished:  # operator quit: shutdown() sent the release command and emitted its record
            return self._final_record()

        # Is the robot still ours and the link timely? (before anything new is commanded)
        events: list[SafetyEvent] = []
        watch_delay = self.mode in (Mode.STAND_UP, Mode.POLICY)
        # While the round-trip probe waits for its answer the state cannot yet reflect the step: its timeout is
        # the check then.
        probing = self.mode == Mode.STAND_UP and self._stand is not None and self._stand.probing
        in_force = None if probing else self._in_force
        lost = self.bus.control_lost()
        if lost is not None and self.mode == Mode.WAIT_STATE:
            # Before the stand-up only damping has been sent: the robot lies as it lay, whoever holds control.
            self._hiccup(lost, now, events)
            lost = None
        fault, why = self._supervisor.check(lost, state, in_force, watch_delay)
        if fault is not None:
            self._fault(fault, why, now, events)

        frame, din = None, None
        if self._stack is not None:
            assert self.camera is not None
            latest = self.camera.latest()
            din = self._stack.update(latest, now)
            self._depth_stale = din.stale
            if latest is not None and latest.index != self._last_frame_index:
                self._last_frame_index = latest.index
                frame = latest
        t, timings.depth_s = _lap(t)

        self._mode_logic(state, now, din)
        if self.finished:
            return self._final_record()

        record = StepRecord(stamp, self._periods, self.mode, self.mode_reason, state, None, None, events, timings)  # type: ignore[arg-type]
        depth_status = None
        if self.mode == Mode.POLICY:
            q_req, kp, kd = self._policy_request(state, now, din, record)
            t, timings.observation_s = _lap(t)
            timings.observation_s -= record.latency_s if math.isfinite(record.latency_s) else 0.0
            timings.policy_s = record.latency_s if math.isfinite(record.latency_s) else 0.0
            if din is not None:
                spec = self._depth_spec
                hold_s = self.profile.safety.depth_hold_max_age_s
                depth_status = DepthStatus(din.age_s, spec.max_age_s, spec.stale_fallback, hold_s)
        elif self.mode == Mode.STAND_UP:
            q_req, kp, kd = self._stand_request(state, now, events), self.profile.stand.kp, self.profile.stand.kd
            record.mode, record.mode_reason = self.mode, self.mode_reason
        else:
            q_req = None

        self._overspeed = overspeed_counts(self.limits, state.dq, self._overspeed)
        if q_req is not None and record.action is not None:
            bad, why = check_action(record.action, self.profile.safety.max_abs_action)
            if bad is not None:
                self._fault(bad, why, now, record.safety_events)
                record.mode, record.mode_reason, q_req = self.mode, self.mode_reason, None
        if q_req is not None:
            result = guard(self.limits, state, now, q_req, kp, kd, self._prev_target, depth=depth_status,
                           dry_run=self.dry_run, overspeed=self._overspeed,
                           over_travel=self.mode == Mode.POLICY)  # fmt: skip
            if result.fault is not None:
                self.latch.trip(result.fault, result.reason)
                self._set_mode(Mode.DAMP, f"safety: {result.reason}", now)
                record.mode, record.mode_reason = self.mode, self.mode_reason
                record.safety_events.append(SafetyEvent(result.fault.value, result.reason))
            else:
                if result.clipped_limit or result.clipped_step or result.clipped_torque:
                    record.safety_events.append(
                        SafetyEvent(
                            "clipped",
                            f"soft limit {result.clipped_limit}, step {result.clipped_step}, "
                            f"torque {result.clipped_torque} joints",
                        )
                    )
                if result.depth_fallback:
                    record.safety_events.append(SafetyEvent("depth_hold", result.reason))
        else:
            reason = "dry run" if self.dry_run else self.mode_reason
            result = GuardResult(damping_command(self.limits, state, now), self.latch.fault, reason, True)
        self._prev_target = None if result.damping else result.command.q
        t, timings.guard_s = _lap(t)

        self.bus.send(result.command)
        self._in_force = result.command
        if self._end_at is not None:
            # Control was lost: damping is what the sender streams now, so asking for control again cannot put
            # anything but damping on the robot. Every period of the hold, in case the request itself was lost.
            self.bus.retake_control()
        t, timings.send_s = _lap(t)

        # After the send, so that the command is not late for it: a period after a frame was taken (never the
        # frame's own period, which already pays its preprocessing and inference) computes the depth features
        # of the stack the next frame will present, so that period runs only the rest of the graph.
        if din is not None and din.changed:
            self._prefetch_due = True
        elif self._prefetch_due and self.mode == Mode.POLICY and self._policy_step is not None:
            assert self._stack is not None
            self._prefetch_due = False
            upcoming = self._stack.upcoming() if self._policy_step.prefetches_depth else None
            if upcoming is not None:
                self._policy_step.prefetch_depth(upcoming)
                t, timings.prefetch_s = _lap(t)

        record.command, record.safety = result.command, result
        record.transitions = self.transitions[n_transitions:]
        # a bus whose states nothing else holds (SimRobot's fresh_states) needs no copy for the record
        record.state = state if getattr(self.bus, "fresh_states", False) else state.copy()
        if frame is not None:
            record.depth_frame = frame
        if din is not None:
            # The stack's array changes only with din.changed: copy it then, and hand the same copy to the records of
            # the periods in between (the stack is tens of kB; copying it every period cost more than the guard).
            if din.changed or self._depth_copy is None:
                self._depth_copy = din.array.copy()
            record.depth_input, record.depth_changed, record.depth_age_s = self._depth_copy, din.changed, din.age_s
        if self.record_ground_truth:
            record.ground_truth = self.bus.ground_truth()  # type: ignore[attr-defined]
        self._periods += 1
        self._emit(record)
        self.loop.done()
        return record

    def _final_record(self) -> StepRecord:
        self._periods += 1
        self.loop.done()
        assert self.last_record is not None
        return self.last_record

    def _emit(self, record: StepRecord) -> None:
        self.last_record = record
        for observer in self.observers:
            observer(record)

    # ---- mode logic ---------------------------------------------------------------------------------------

    def _fault(self, fault: Fault, reason: str, now: float, events: list[SafetyEvent]) -> None:
        """Latch ``fault`` and damp. A loss of control also ends the run after ``damping.safety_hold_s``."""
        self.latch.trip(fault, reason)
        events.append(SafetyEvent(fault.value, reason))
        if fault == Fault.CONTROL_LOST:
            self.control_losses.append(reason.removeprefix("lost control: "))
            if self._end_at is None:
                self._end_at = now + self.profile.damping.safety_hold_s
        if self.mode in (Mode.WAIT_STATE, Mode.STAND_UP, Mode.POLICY):
            self._set_mode(Mode.DAMP, f"safety: {reason}", now)

    def _hiccup(self, why: str, now: float, events: list[SafetyEvent]) -> None:
        """A state gap or a stall of our sender before the stand-up: re-take control (damping is what is being
        sent) and watch the state afresh for ``fresh_state_s``; a warning, not a fault."""
        self.warnings.append(why)
        self._last_warning = (now, why)
        events.append(SafetyEvent("hiccup", why))
        log.warning("before the stand-up: %s: control re-taken from damping, the state is checked afresh", why)
        self.bus.retake_control()
        self._fresh_since = math.nan
        self._rest_periods = 0

    def _on_event(self, event: OperatorEvent, now: float) -> None:
        log.info("operator: %s (mode %s)", event.value, self.mode.value)
        if event == OperatorEvent.QUIT:
            self.shutdown("operator quit")
        elif event == OperatorEvent.ESTOP:
            self.latch.trip(Fault.OPERATOR_ESTOP, "emergency stop")
            self._set_mode(Mode.DAMP, "operator emergency stop", now)
        elif event == OperatorEvent.STOP:
            if self.mode in (Mode.WAIT_STATE, Mode.STAND_UP, Mode.POLICY):
                self._set_mode(Mode.DAMP, "operator stop", now)
        elif event == OperatorEvent.RESET:
            self.latch.reset()
            if self.mode == Mode.DAMP:
                self._set_mode(Mode.WAIT_STATE, "operator reset", now)
        elif event == OperatorEvent.START_POLICY:
            if self.mode == Mode.STAND_UP and self._stand_done() and self.card is not None and not self._depth_stale:
                self._set_mode(Mode.POLICY, "operator start", now)
            else:
                why = (
                    "no policy"
                    if self.card is None
                    else "no fresh depth"
                    if self._depth_stale and self.mode == Mode.STAND_UP and self._stand_done()
                    else f"not standing ({self.mode.value})"
                )
                log.info("start ignored: %s", why)

    def _state_ready(self, state: RobotState, now: float, din: DepthInput | None) -> str | None:
        """Why the state is not good enough to leave WAIT_STATE (None when it is)."""
        fault, reason, _ = check_faults(self.limits, state, now)
        if fault == Fault.STALE_STATE:
            self._fresh_since = math.nan
        elif math.isnan(self._fresh_since):
            self._fresh_since = now
        if fault is not None and fault != Fault.JOINT_RANGE:
            return reason
        if state.imu.is_all_zero():
            return "IMU reads all zeros (is the robot sending state to this computer? check network.toml)"
        slack = self.profile.safety.wait_joint_tolerance
        lo, hi = self.limits.hard_lower - slack, self.limits.hard_upper + slack
        out = (state.q < lo) | (state.q > hi)
        if out.any():
            i = int(np.argmax(out))
            return f"joint {self.profile.joints.names[i]} reads {state.q[i]:.3f} rad, outside its range"
        if self.skip_stand_up:
            return "no fresh depth frame yet" if din is not None and din.stale else None
        # The stand-up's probe step measures the round trip by the robot's answer, so it must start from rest.
        moving = not_at_rest(state.dq, self.profile.safety.rest_speed_rad_s, self.profile.joints.names)
        self._rest_periods = 0 if moving else self._rest_periods + 1
        if moving:
            return moving
        if self._rest_periods < self.profile.safety.rest_periods:
            return f"robot settling ({self._rest_periods} of {self.profile.safety.rest_periods} periods at rest)"
        fresh_s, need_s = now - self._fresh_since, self.profile.safety.fresh_state_s
        if fresh_s < need_s - 1e-9:
            return f"state fresh for {fresh_s:.2f} of {need_s:g} s"
        return None

    def _mode_logic(self, state: RobotState, now: float, din: DepthInput | None) -> None:
        if self.mode == Mode.WAIT_STATE:
            problem = self._state_ready(state, now, din)
            if problem is None:
                if self.skip_stand_up and self.card is not None and not self.latch.latched:
                    self._set_mode(Mode.POLICY, "state valid; stand-up skipped", now)
                else:
                    self._set_mode(Mode.STAND_UP, "state valid", now)
            elif now - self._t_mode > self.wait_state_timeout_s:
                self._wait_problem = problem
                self.shutdown(f"no valid state: {problem}")
                raise UserError(f"no valid robot state within {self.wait_state_timeout_s:g} s: {problem}")
        elif self.mode == Mode.STAND_UP:
            if self._stand_done() and self.auto and self.card is not None and (din is None or not din.stale):
                self._set_mode(Mode.POLICY, "stand-up complete", now)
        elif self.mode == Mode.DAMP and self._end_at is not None and now >= self._end_at:
            self.shutdown(f"lost control: {self.control_losses[0]}")
        elif self.mode == Mode.DAMP and self.auto_release_s is not None and now - self._t_mode >= self.auto_release_s:
            self.shutdown(f"{self.auto_release_s:g} s in damping")

    def _stand_done(self) -> bool:
        return self._stand is not None and self._stand.done

    def _stand_request(self, state: RobotState, now: float, events: list[SafetyEvent]) -> np.ndarray | None:
        """The stand-up's target (probe, then spline); None when the probe faulted (the controller damps then)."""
        assert self._stand is not None
        target, fault, reason = self._stand.request(state, now)
        if self._stand.round_trip_s is not None:
            self.round_trip_s = self._stand.round_trip_s
        if fault is not None:
            self._fault(fault, reason, now, events)
        return target

    def _enter_policy(self, now: float) -> None:
        assert self._policy_step is not None
        self._policy_step.reset()
        self._t_policy = now

    def _policy_request(
        self, state: RobotState, now: float, din: DepthInput | None, record: StepRecord
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        assert self._policy_step is not None
        command = self.command_source.command(now - self._t_policy)
        if din is None:
            out = self._policy_step(state, command)
        else:
            out = self._policy_step(state, command, din.array, din.changed)
        self.policy_steps += 1
        record.velocity_command, record.observation, record.action = out.command, out.observation, out.action
        record.estimates, record.latency_s, record.step = out.estimates, out.latency_s, out.step
        return out.q_sdk, self._policy_step.kp_sdk, self._policy_step.kd_sdk

    # ---- status ---------------------------------------------------------------------------------------------

    def status_line(self) -> str:
        """Mode, loop rate, p99 compute, roll/pitch, commanded and estimated velocity (for the live display)."""
        rec = self.last_record
        stats = self.loop.stats
        recent = stats.recent_compute(250)
        p99 = float(np.percentile(recent, 99)) * 1e3 if recent.size else math.nan
        s = stats.summary() if stats.count > 1 else None
        rate = s.rate_hz if s is not None else math.nan
        parts = [f"{self.mode.value:<10}", f"{rate:5.1f} Hz", f"p99 {p99:5.2f} ms"]
        if rec is not None:
            roll, pitch = (math.degrees(a) for a in rec.state.imu.rpy[:2])
            parts.append(f"roll {roll:+5.1f} pitch {pitch:+5.1f} deg")
            if rec.velocity_command is not None:
                parts.append("cmd " + _vec(rec.velocity_command))
            v_hat = (rec.estimates or {}).get("v_hat")
            if v_hat is not None:
                parts.append("v_hat " + _vec(v_hat))
        if self.latch.latched:
            parts.append(f"FAULT {self.latch.reason}")
        elif self._last_warning is not None and self.clock.now() - self._last_warning[0] < WARNING_SHOWN_S:
            parts.append(f"WARN {self._last_warning[1]} (before the stand-up; re-took control)")
        return " | ".join(parts)


def _vec(v: Sequence[float]) -> str:
    return "(" + ", ".join(f"{float(x):+.2f}" for x in v[:3]) + ")"


def _lap(t: float) -> tuple[float, float]:
    now = time.perf_counter()
    return now, now - t
