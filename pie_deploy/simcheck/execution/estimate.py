"""What a suite will cost before it runs: core-hours extrapolated from a short measured sample of its own trials,
and the wall time on the executor that will run it.

The sample is a spread of the suite's trials (every terrain, evenly through the list) run on that executor; their
results are real and count in the suite (nothing is run twice). Core-seconds per trial are the trials' own wall
times (each worker runs one trial on one core); the wall time assumes the executor's workers stay busy.
"""

from __future__ import annotations

from dataclasses import dataclass

from pie_deploy.simcheck.trial.results import TrialResult
from pie_deploy.simcheck.trial.spec import TrialSpec


@dataclass(frozen=True)
class CostEstimate:
    trials: int
    sampled: int
    #: Mean wall seconds of one sampled trial on one core, and its mean simulated seconds.
    core_s_per_trial: float
    sim_s_per_trial: float
    workers: int
    executor: str

    @property
    def core_hours(self) -> float:
        return self.core_s_per_trial * self.trials / 3600.0

    @property
    def wall_hours(self) -> float:
        return self.core_hours / max(1, self.workers)

    def line(self) -> str:
        return (
            f"estimate: {self.trials} trials, {self.core_hours:.3g} core-hours "
            f"({self.core_s_per_trial:.3g} s per trial, {self.sim_s_per_trial:.3g} simulated s, from {self.sampled} "
            f"measured), about {_duration(self.wall_hours)} on {self.workers} {self.executor} workers"
        )

    def to_dict(self) -> dict[str, float | int | str]:
        return {
            "trials": self.trials,
            "sampled": self.sampled,
            "core_s_per_trial": self.core_s_per_trial,
            "sim_s_per_trial": self.sim_s_per_trial,
            "core_hours": self.core_hours,
            "wall_hours": self.wall_hours,
            "workers": self.workers,
            "executor": self.executor,
        }


def sample_indices(specs: list[TrialSpec], count: int) -> list[int]:
    """``count`` trial indices spread over the suite: round-robin over the terrains, evenly within each."""
    by_terrain: dict[str, list[int]] = {}
    for i, spec in enumerate(specs):
        by_terrain.setdefault(spec.terrain.name, []).append(i)
    groups = list(by_terrain.values())
    picked: list[int] = []
    per = -(-count // max(1, len(groups)))  # ceil
    for members in groups:
        step = max(1, len(members) // per)
        picked += members[::step][:per]
    return sorted(picked[: max(0, count)] if len(picked) > count else picked)


def estimate_cost(total: int, sample: list[TrialResult], *, workers: int, executor: str) -> CostEstimate:
    """The cost of ``total`` trials like ``sample`` (measured) on ``workers`` workers of ``executor``."""
    if not sample:
        raise ValueError("an estimate needs at least one measured trial")
    return CostEstimate(
        trials=total,
        sampled=len(sample),
        core_s_per_trial=sum(r.wall_s for r in sample) / len(sample),
        sim_s_per_trial=sum(r.sim_time_s for r in sample) / len(sample),
        workers=workers,
        executor=executor,
    )


def _duration(hours: float) -> str:
    if hours < 1 / 60:
        return f"{hours * 3600:.0f} s"
    if hours < 1:
        return f"{hours * 60:.0f} min"
    return f"{hours:.1f} h"
