"""Aggregate trial results into a suite summary and check the suite's thresholds.

Pure functions of the results (no simulation here), so the summary is identical whatever the number of workers.
Groupings: success per (terrain, level), mean terminated level per terrain (column trials), success per
camera-error kind and value (averaged over terrains, like the paper's Fig. 3), success per phase, termination
reason counts, and estimator errors (RMSE and bias) per terrain and per camera-error level.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from dataclasses import dataclass, field
from typing import Any

from pie_deploy.simcheck.suites import Suite
from pie_deploy.simcheck.trial.results import ErrorStats, TrialResult
from pie_deploy.simcheck.trial.spec import CONTACT_LINKS
from pie_deploy.simcheck.trial.tracking import FIGURES


@dataclass
class ThresholdCheck:
    name: str
    value: float
    limit: float
    #: "min": value must be >= limit; "max": value must be <= limit.
    sense: str
    passed: bool


@dataclass
class SuiteSummary:
    suite: str
    trials: int
    success_rate: float
    phase_success: dict[str, float]
    reasons: dict[str, int]
    #: "terrain" or "terrain L<level>" -> success rate.
    success_by_level: dict[str, dict[int, float]]
    mean_terminated_level: dict[str, float]
    #: camera error kind -> {value: success rate averaged over the terrains}.
    camera_error_curves: dict[str, dict[float, float]]
    #: grouping ("terrain=gap", "camera_error=gaussian_std_m:0.1") -> estimate -> {"rmse", "bias", "n"}.
    estimates: dict[str, dict[str, dict[str, float]]]
    #: Link -> terrain contacts (not terminating ones alone) per metre of forward progress, over all trials:
    #: total contacts / total distance (trials that went backwards count no distance).
    contacts_per_m: dict[str, float] = field(default_factory=dict)
    #: Tracking and intervention figure -> mean over the trials that have it (see trial.tracking.FIGURES).
    tracking: dict[str, float] = field(default_factory=dict)
    checks: list[ThresholdCheck] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    def to_dict(self) -> dict[str, Any]:
        from pie_deploy.config.schema import to_dict

        out = to_dict(self)
        out["passed"] = self.passed
        # JSON keys must be strings.
        out["success_by_level"] = {t: {str(k): v for k, v in d.items()} for t, d in self.success_by_level.items()}
        out["camera_error_curves"] = {
            t: {f"{k:g}": v for k, v in d.items()} for t, d in self.camera_error_curves.items()
        }
        return out


def _rate(values: list[bool]) -> float:
    return sum(values) / len(values) if values else float("nan")


def _mean(values: list[float]) -> float:
    return sum(values) / len(values) if values else float("nan")


def _stats_dict(s: ErrorStats) -> dict[str, float]:
    return {"rmse": s.rmse, "bias": s.bias, "n": float(s.n)}


def summarise(suite: Suite, results: list[TrialResult]) -> SuiteSummary:
    """Summary of ``results`` (in any order: every aggregate sorts its keys) with the suite's thresholds checked."""
    phase_ok: dict[str, list[bool]] = defaultdict(list)
    by_level: dict[str, dict[int, list[bool]]] = defaultdict(lambda: defaultdict(list))
    terminated: dict[str, list[float]] = defaultdict(list)
    curves: dict[str, dict[float, list[bool]]] = defaultdict(lambda: defaultdict(list))
    est: dict[str, dict[str, ErrorStats]] = defaultdict(dict)
    for r in results:
        labels = r.spec.labels
        reached = {p.name: p.success for p in r.phases}
        for phase in r.spec.phases:
            phase_ok[phase.name].append(reached.get(phase.name, False))
        terrain = r.spec.terrain.name
        if r.terminated_level is not None:
            terminated[terrain].append(float(r.terminated_level))
        elif "level" in labels:
            by_level[terrain][int(labels["level"])].append(r.success)
        if "camera_error" in labels:
            curves[labels["camera_error"]][float(labels["camera_error_value"])].append(r.success)
        groupings = [f"terrain={terrain}"]
        if "camera_error" in labels:
            groupings.append(f"camera_error={labels['camera_error']}:{float(labels['camera_error_value']):g}")
        for g in groupings:
            for name, stats in r.estimates.items():
                est[g][name] = est[g].get(name, ErrorStats()).merge(stats)
    summary = SuiteSummary(
        suite=suite.name,
        trials=len(results),
        success_rate=_rate([r.success for r in results]),
        phase_success={k: _rate(v) for k, v in phase_ok.items()},
        reasons=dict(sorted(Counter(r.reason for r in results).items())),
        success_by_level={t: {lv: _rate(v) for lv, v in sorted(d.items())} for t, d in sorted(by_level.items())},
        mean_terminated_level={t: _mean(v) for t, v in sorted(terminated.items())},
        camera_error_curves={k: {x: _rate(v) for x, v in sorted(d.items())} for k, d in sorted(curves.items())},
        estimates={g: {n: _stats_dict(s) for n, s in sorted(d.items())} for g, d in sorted(est.items())},
        tracking=tracking_means(results),
    )
    summary.contacts_per_m = contacts_per_metre(results)
    summary.checks = check_thresholds(suite, summary, results)
    return summary


def contacts_per_metre(results: list[TrialResult]) -> dict[str, float]:
    """Link -> contacts per metre pooled over ``results`` (NaN when they went nowhere)."""
    distance = sum(max(0.0, r.metrics.get("distance_m", 0.0)) for r in results)
    counts = {link: sum(r.metrics.get(f"contacts_{link}", 0.0) for r in results) for link in CONTACT_LINKS}
    return {link: (n / distance if distance > 0 else float("nan")) for link, n in counts.items()}
def tracking_means(results: list[TrialResult]) -> dict[str, float]:
    """Each tracking figure's mean over the trials where it is a number (NaN where none is)."""
    out = {}
    for name in FIGURES:
        values = [r.metrics[name] for r in results if r.metrics.get(name, float("nan")) == r.metrics.get(name)]
        out[name] = round(_mean(values), 6) if values else float("nan")
    return out


def check_thresholds(suite: Suite, summary: SuiteSummary, results: list[TrialResult]) -> list[ThresholdCheck]:
    t = suite.thresholds
    checks: list[ThresholdCheck] = []

    def add(name: str, value: float, limit: float, sense: str) -> None:
        ok = value == value and (value >= limit if sense == "min" else value <= limit)  # NaN fails
        checks.append(ThresholdCheck(name, value, limit, sense, ok))

    if t.min_success_rate is not None:
        add("success rate", summary.success_rate, t.min_success_rate, "min")
    for phase, limit in t.min_phase_success.items():
        add(f"phase {phase} success", summary.phase_success.get(phase, float("nan")), limit, "min")
    for terrain, limit in t.min_mean_terminated_level.items():
        if terrain == "all":
            levels = [float(r.terminated_level) for r in results if r.terminated_level is not None]
            add("mean terminated level", _mean(levels), limit, "min")
        else:
            add(
                f"mean terminated level {terrain}",
                summary.mean_terminated_level.get(terrain, float("nan")),
                limit,
                "min",
            )
    for name, limit in t.max_estimate_rmse.items():
        pooled = ErrorStats()
        for r in results:
            if name in r.estimates:
                pooled = pooled.merge(r.estimates[name])
        if pooled.n:
            add(f"{name} RMSE", pooled.rmse, limit, "max")
    for sense, limits in (("max", t.max_tracking), ("min", t.min_tracking)):
        for name, limit in limits.items():
            value = summary.tracking.get(name, float("nan"))
            add(name, abs(value) if name == "yaw_drift_rad_s" else value, limit, sense)
    return checks
