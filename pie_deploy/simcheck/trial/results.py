"""What one trial gave: `TrialResult` (outcome, termination reason, the level where a column trial ended,
per-phase outcomes, metrics, estimator errors and a trajectory summary) and its parts."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from pie_deploy.config.schema import to_dict
from pie_deploy.simcheck.trial.spec import TrialSpec, spec_from_dict, spec_to_dict


@dataclass
class ErrorStats:
    """Running sums of an estimate's error (estimate - truth), pooled over elements and steps; mergeable."""

    n: int = 0
    total: float = 0.0
    total_sq: float = 0.0

    def add(self, error: Any) -> None:
        import numpy as np

        e = np.asarray(error, dtype=np.float64).ravel()
        sq = float(np.dot(e, e))
        if sq != sq or sq == float("inf"):  # a NaN or inf somewhere (or an overflow): drop the non-finite entries
            e = e[np.isfinite(e)]
            sq = float(np.dot(e, e))
        # (e . e is finite exactly when every entry is and the squares do not overflow: most calls skip the filter)
        self.n += int(e.size)
        self.total += float(e.sum())
        self.total_sq += sq

    def add_rows(self, errors: Any) -> None:
        """`add` of each row of ``errors`` (periods, elements) in order: the same sums, without a period's call
        overhead where a batch of rows is finite (each row's dot product and sum are still taken one by one, as
        `add` takes them, so the totals are the same to the bit)."""
        import numpy as np

        if not np.isfinite(errors).all():
            for row in errors:
                self.add(row)
            return
        total, total_sq = self.total, self.total_sq
        dot = np.dot
        for row in errors:
            total_sq += float(dot(row, row))
            total += float(row.sum())
        self.n += int(errors.size)
        self.total, self.total_sq = total, total_sq

    def merge(self, other: ErrorStats) -> ErrorStats:
        return ErrorStats(self.n + other.n, self.total + other.total, self.total_sq + other.total_sq)

    @property
    def bias(self) -> float:
        return self.total / self.n if self.n else float("nan")

    @property
    def rmse(self) -> float:
        return (self.total_sq / self.n) ** 0.5 if self.n else float("nan")


@dataclass
class PhaseResult:
    """How one phase went: ``success``, the reason it ended, simulated seconds spent, forward distance (m)."""

    name: str
    success: bool
    reason: str
    duration_s: float
    distance_m: float


@dataclass
class TrialResult:
    """The outcome of one trial. Everything but ``wall_s`` is a deterministic function of the spec and policy."""

    trial_id: str
    spec: TrialSpec
    outcome: Literal["success", "fail"]
    reason: str
    #: Phase during which the trial ended (the last phase when it completed).
    phase: str
    sim_time_s: float
    phases: list[PhaseResult]
    #: Column trials: the level the robot was on when it terminated (10 when it finished the column).
    terminated_level: int | None = None
    #: distance_m, mean_vx, vx_rmse (against the command), max_roll_deg, max_pitch_deg, max_torque_nm, ...
    metrics: dict[str, float] = field(default_factory=dict)
    #: Estimate name -> error statistics against the simulator's ground truth (v_hat m/s, others m).
    estimates: dict[str, ErrorStats] = field(default_factory=dict)
    #: Sampled every TRAJECTORY_DT_S: t, x, y, z (world, m), roll, pitch, yaw (rad).
    trajectory: dict[str, list[float]] = field(default_factory=dict)
    #: Why the controller left the policy, when it did (its transition reason), else "".
    detail: str = ""
    wall_s: float = 0.0

    @property
    def success(self) -> bool:
        return self.outcome == "success"

    def to_dict(self) -> dict[str, Any]:
        out = to_dict(self)
        out["spec"] = spec_to_dict(self.spec)
        out["estimates"] = {
            k: {"n": v.n, "rmse": v.rmse, "bias": v.bias, "total": v.total, "total_sq": v.total_sq}
            for k, v in self.estimates.items()
        }
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<result>") -> TrialResult:
        """The inverse of `to_dict` (also after a JSON round trip, where NaN was written as null)."""
        nan = float("nan")
        return cls(
            trial_id=data["trial_id"],
            spec=spec_from_dict(data["spec"], source),
            outcome=data["outcome"],
            reason=data["reason"],
            phase=data["phase"],
            sim_time_s=data["sim_time_s"],
            phases=[PhaseResult(**p) for p in data["phases"]],
            terminated_level=data.get("terminated_level"),
            metrics={k: nan if v is None else v for k, v in data.get("metrics", {}).items()},
            estimates={k: ErrorStats(v["n"], v["total"], v["total_sq"]) for k, v in data.get("estimates", {}).items()},
            trajectory={k: [nan if x is None else x for x in v] for k, v in data.get("trajectory", {}).items()},
            detail=data.get("detail", ""),
            wall_s=data.get("wall_s", 0.0),
        )

    def comparable(self) -> dict[str, Any]:
        """Everything deterministic (for replay and worker-count checks): the dict without wall time, NaN as None."""
        out = self.to_dict()
        out.pop("wall_s")
        return _nan_to_none(out)


def _nan_to_none(obj: Any) -> Any:
    if isinstance(obj, float) and obj != obj:
        return None
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_nan_to_none(v) for v in obj]
    return obj
