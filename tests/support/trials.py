"""A small two-phase trial spec for tests (stand 1 s, then walk 1 m within 4 s on flat ground)."""

from __future__ import annotations

from dataclasses import replace

from hal.sim.randomisation import draw
from pie_deploy.simcheck.suites import expand, load_suite
from pie_deploy.simcheck.trial.spec import Phase, TerrainRef, TrialSpec


def make_spec(**changes) -> TrialSpec:
    """Seed 3 with its Table II draw; ``changes`` replace fields."""
    base = TrialSpec(
        suite="t",
        name="x",
        seed=3,
        terrain=TerrainRef(),
        phases=[
            Phase("stand", (0.0, 0.0, 0.0), 1.0),
            Phase("walk", (0.5, 0.0, 0.0), 4.0, goal="distance", distance_m=1.0),
        ],
        randomisation=draw(3),
    )
    return replace(base, **changes)


def smoke_spec(policy, card=None) -> TrialSpec:
    """The smoke suite's one trial for ``policy``."""
    (spec,) = expand(load_suite("smoke"))
    return spec.with_policy(policy, card)


def shorten(spec: TrialSpec, seconds: float = 2.0) -> TrialSpec:
    """``spec`` with every phase cut to at most ``seconds``."""
    phases = [replace(p, duration_s=min(p.duration_s, seconds)) for p in spec.phases]
    return replace(spec, phases=phases)
