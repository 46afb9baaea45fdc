"""Foot-contact study (issue 14 item 2): how the foot/ground contact model changes a trotting policy's speed and yaw.

Each variant runs the same trial through the real controller on SimRobot at 1 kHz (``run_trial``): stand 2 s, then
walk 20 s on flat ground at a 0.5 m/s forward command, nominal dynamics. Figures per variant, from the trial's
trajectory (world frame, 10 Hz samples) over the walk phase: mean forward speed (m/s, along the robot's heading),
its error against the command, lateral speed, and yaw drift (deg, end minus start of the walk). Body contacts do not
end these trials (the study measures walking, not the trial rule); a fall does.

A variant edits the MuJoCo spec that `hal.sim.model.build_model` copies for every trial (foot sphere radius,
condim, torsional/rolling friction, solref/solimp of foot and ground, integrator), for the duration of its trials
only. Usage::

    python benchmarks/study_foot_contact.py policies/lite3_blind_sim.onnx [--variants baseline,r018,...]
    python benchmarks/study_foot_contact.py [POLICY] --short

``--short`` (CI) walks 2 s instead of 20 s, for the baseline and one variant (default policy: the shipped
``lite3_blind_sim.onnx``), and checks that the study ran what it names: each trial completed and walked its
seconds, the figures are finite and forward, the variant's edit was in force for its trial (and gone after it) and
changed the walk. Exit 1 and a FAILED line when a check fails.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import mujoco
import numpy as np

import hal.sim.model as sim_model
from hal.sim.model import FOOT_GEOMS
from pie_deploy.simcheck.trial import Phase, Termination, TerrainRef, TrialSpec
from pie_deploy.simcheck.trial.run import run_trial

SPEED = 0.5
WALK_S = 20.0
STAND_S = 2.0


@dataclass(frozen=True)
class WalkFigures:
    mean_speed: float  #: m/s along the heading, walk phase
    speed_error: float  #: |mean_speed - command|, m/s
    lateral_speed: float  #: m/s, mean, left positive
    yaw_drift_deg: float  #: end minus start of the walk phase
    outcome: str
    walked_s: float
    #: RMSE of the policy's v_hat against the simulator's base velocity (m/s), whole trial; nan without v_hat.
    v_hat_rmse: float = math.nan


def walk_figures(policy: Path, speed: float = SPEED, seconds: float = WALK_S, seed: int = 0) -> WalkFigures:
    """One trial at ``speed`` for ``seconds`` (see the module docstring)."""
    spec = TrialSpec(
        suite="foot-contact",
        name=f"walk-{speed}",
        seed=seed,
        terrain=TerrainRef("flat"),
        phases=[
            Phase("stand", (0.0, 0.0, 0.0), STAND_S),
            Phase("walk", (speed, 0.0, 0.0), seconds),
        ],
        termination=replace(Termination(), body_collision=False, stuck_window_s=1e3),
    ).with_policy(policy)
    result = run_trial(spec)
    tr = result.trajectory
    t, x, y, yaw = (np.asarray(tr[k]) for k in ("t", "x", "y", "yaw"))
    walk = t >= STAND_S
    t, x, y, yaw = t[walk], x[walk], y[walk], np.unwrap(yaw[walk])
    if len(t) < 3:
        return WalkFigures(math.nan, math.nan, math.nan, math.nan, result.reason, 0.0)
    v_hat = result.estimates.get("v_hat")
    dt = np.diff(t)
    vx_w, vy_w = np.diff(x) / dt, np.diff(y) / dt
    heading = yaw[:-1]
    forward = np.cos(heading) * vx_w + np.sin(heading) * vy_w
    lateral = -np.sin(heading) * vx_w + np.cos(heading) * vy_w
    mean_speed = float(np.mean(forward))
    return WalkFigures(
        mean_speed=mean_speed,
        speed_error=abs(mean_speed - speed),
        lateral_speed=float(np.mean(lateral)),
        yaw_drift_deg=math.degrees(float(yaw[-1] - yaw[0])),
        outcome=result.reason or result.outcome,
        walked_s=float(t[-1] - t[0]),
        v_hat_rmse=v_hat.rmse if v_hat is not None else math.nan,
    )


# ---- variants: edits of the MuJoCo spec ---------------------------------------------------------------------

SpecEdit = Callable[[mujoco.MjSpec], None]


def _feet(edit: Callable[[mujoco.MjsGeom], None]) -> SpecEdit:
    def apply(spec: mujoco.MjSpec) -> None:
        for name in FOOT_GEOMS:
            edit(spec.geom(name))

    return apply


def _setattr(obj: object, name: str, value: object) -> None:
    setattr(obj, name, value)


def _integrator(kind: int) -> SpecEdit:
    return lambda spec: _setattr(spec.option, "integrator", kind)


VARIANTS: dict[str, SpecEdit | None] = {
    "baseline": None,
    "radius_0.018": _feet(lambda g: _setattr(g, "size", [0.018, 0.0, 0.0])),
    "radius_0.026": _feet(lambda g: _setattr(g, "size", [0.026, 0.0, 0.0])),
    "radius_0.030": _feet(lambda g: _setattr(g, "size", [0.030, 0.0, 0.0])),
    "condim_1": _feet(lambda g: _setattr(g, "condim", 1)),
    "condim_4_torsion_0.01": _feet(lambda g: (_setattr(g, "condim", 4), _setattr(g, "friction", [1.0, 0.01, 0.0001]))),
    "condim_4_torsion_0.03": _feet(lambda g: (_setattr(g, "condim", 4), _setattr(g, "friction", [1.0, 0.03, 0.0001]))),
    "condim_6_torsion_0.02_roll_0.002": _feet(
        lambda g: (_setattr(g, "condim", 6), _setattr(g, "friction", [1.0, 0.02, 0.002]))
    ),
    "solref_0.005": _feet(lambda g: _setattr(g, "solref", [0.005, 1.0])),
    "solref_0.04_soft": _feet(lambda g: _setattr(g, "solref", [0.04, 1.0])),
    "solimp_soft": _feet(lambda g: _setattr(g, "solimp", [0.5, 0.95, 0.01, 0.5, 2.0])),
    "integrator_euler": _integrator(int(mujoco.mjtIntegrator.mjINT_EULER)),
    "integrator_rk4": _integrator(int(mujoco.mjtIntegrator.mjINT_RK4)),
}


@contextlib.contextmanager
def spec_variant(edit: SpecEdit | None) -> Iterator[None]:
    """Trials built inside see the base spec with ``edit`` applied (the cached spec is restored afterwards)."""
    if edit is None:
        yield
        return
    original = sim_model._base_spec
    spec = original().copy()
    edit(spec)
    sim_model._base_spec = lambda: spec  # type: ignore[assignment]
    try:
        yield
    finally:
        sim_model._base_spec = original  # type: ignore[assignment]


ROOT = Path(__file__).resolve().parents[1]
SHORT_WALK_S = 2.0
SHORT_VARIANT, SHORT_RADIUS = "radius_0.026", 0.026  #: the short mode's variant and the foot radius it sets (m)


def _foot_radius() -> float:
    """The first foot sphere's radius (m) in the spec the trials are built from now."""
    return float(sim_model._base_spec().geom(FOOT_GEOMS[0]).size[0])


def short_check(policy: Path) -> int:
    """The baseline and `SHORT_VARIANT` for `SHORT_WALK_S` (see the module docstring)."""
    problems = []
    base_radius = _foot_radius()
    rows = {}
    for name in ("baseline", SHORT_VARIANT):
        with spec_variant(VARIANTS[name]):
            radius = _foot_radius()
            rows[name] = f = walk_figures(policy, seconds=SHORT_WALK_S)
        want = SHORT_RADIUS if name == SHORT_VARIANT else base_radius
        if radius != want:
            problems.append(f"{name}: the trial's foot radius was {radius} m, expected {want} m")
        if f.outcome != "completed":
            problems.append(f"{name}: the trial ended {f.outcome}")
        if not SHORT_WALK_S - 0.2 <= f.walked_s <= SHORT_WALK_S:
            problems.append(f"{name}: walked {f.walked_s:.2f} s of the trajectory, expected {SHORT_WALK_S:g} s")
        figures = (f.mean_speed, f.speed_error, f.lateral_speed, f.yaw_drift_deg)
        if not all(math.isfinite(v) for v in figures):
            problems.append(f"{name}: figures not finite: {figures}")
        elif f.mean_speed <= 0.0:
            problems.append(f"{name}: mean forward speed {f.mean_speed:.3f} m/s, the robot did not walk forward")
    if _foot_radius() != base_radius:
        problems.append("the variant's edit outlived its trials")
    walks = [(f.mean_speed, f.lateral_speed, f.yaw_drift_deg) for f in rows.values()]
    if walks[0] == walks[1]:
        problems.append(f"{SHORT_VARIANT} gave the baseline's figures exactly: its edit did not reach the trial")
    for p in problems:
        print(f"FAILED: {p}")
    if problems:
        return 1
    print(f"short: baseline and {SHORT_VARIANT} walked {SHORT_WALK_S:g} s at {SPEED} m/s, trials completed, "
          f"figures finite (mean speed {rows['baseline'].mean_speed:.2f} and {rows[SHORT_VARIANT].mean_speed:.2f} "
          f"m/s), the variant in force for its trial only: ok")  # fmt: skip
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("policy", type=Path, nargs="?", help="the policy (.onnx); --short: lite3_blind_sim.onnx")
    parser.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated names")
    parser.add_argument("--seeds", type=int, default=1, help="trials per variant, seeds 0 to N-1 (the nominal walk "
                        "on flat ground draws nothing from its seed: its trials agree)")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    parser.add_argument("--short", action="store_true", help="CI: 2 s walks of two variants, checks only")
    args = parser.parse_args()
    if args.short:
        return short_check(args.policy or ROOT / "policies" / "lite3_blind_sim.onnx")
    if args.policy is None:
        parser.error("the policy is required (or --short)")
    rows = {}
    print(f"{'variant':34s} {'speed m/s':>9s} {'err m/s':>8s} {'lateral':>8s} {'yaw deg':>8s}  outcome")
    for name in args.variants.split(","):
        figures = []
        with spec_variant(VARIANTS[name]):
            for seed in range(args.seeds):
                figures.append(walk_figures(args.policy, seed=seed))
        f = figures[0]
        keys = ("mean_speed", "speed_error", "lateral_speed", "yaw_drift_deg")
        mean = {k: float(np.mean([getattr(g, k) for g in figures])) for k in keys}
        rows[name] = {**mean, "outcomes": [g.outcome for g in figures]}
        print(f"{name:34s} {mean['mean_speed']:9.3f} {mean['speed_error']:8.3f} {mean['lateral_speed']:8.3f} "
              f"{mean['yaw_drift_deg']:8.1f}  {f.outcome}")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
