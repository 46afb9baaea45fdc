"""Trial suites: YAML files under ``scenarios/suites/`` that expand into lists of
:class:`~pie_deploy.simcheck.trial.spec.TrialSpec`.

A suite names groups of trials. Each group lists terrains, levels (or a column of ten levels), terrain variants
(the paper's "sets of environments"), robots per point (each a fresh seed with its own Table II draw), optional
camera-error sweeps (each error kind swept alone over its values) and the command phases. Thresholds decide the
exit code. Expansion is a pure function of the suite and its seed: trial ``i`` always gets the same spec, whatever
the number of worker processes.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from hal.errors import FieldError
from hal.sim.camera import CameraErrors
from hal.sim.randomisation import RandomisationRanges, draw
from pie_deploy.config.schema import build, read_yaml
from pie_deploy.errors import UserError
from pie_deploy.simcheck.trial.spec import NUM_LEVELS, TERRAIN_KINDS, Phase, Termination, TerrainRef, TrialSpec

SUITES_DIR = Path(__file__).resolve().parents[2] / "scenarios" / "suites"
CAMERA_ERROR_KINDS = tuple(f.name for f in fields(CameraErrors))


@dataclass(frozen=True)
class TrialGroup:
    name: str
    phases: list[Phase]
    terrains: list[str] = field(default_factory=lambda: ["flat"])
    #: Levels to run each terrain at (single-level tracks); ignored for columns and flat ground.
    levels: list[int] = field(default_factory=lambda: [1])
    #: Run the ten levels as one column per robot (Table III); the result is the level where it terminated.
    column: bool = False
    #: Terrain variants per terrain ("columns" in Table III, 40 in the paper).
    variants: int = 1
    #: Robots per (terrain, level, variant, camera-error point) (100 in the paper).
    robots: int = 1
    #: Camera-error sweeps: error kind -> values; each point changes one kind and leaves the others at zero.
    camera_errors: dict[str, list[float]] = field(default_factory=dict)
    termination: Termination = field(default_factory=Termination)
    settle_s: float = 0.0
    randomise: bool = True

    def __post_init__(self) -> None:
        for t in self.terrains:
            if t not in TERRAIN_KINDS:
                raise FieldError("terrains", f"unknown terrain {t!r} (known: {', '.join(TERRAIN_KINDS)})")
        if not self.terrains:
            raise FieldError("terrains", "at least one terrain")
        if any(not 1 <= lv <= NUM_LEVELS for lv in self.levels) or not self.levels:
            raise FieldError("levels", f"levels are within 1..{NUM_LEVELS}")
        if self.variants < 1 or self.robots < 1:
            raise FieldError("robots", "variants and robots must be >= 1")
        for kind, values in self.camera_errors.items():
            if kind not in CAMERA_ERROR_KINDS:
                raise FieldError(
                    "camera_errors", f"unknown camera error {kind!r} (known: {', '.join(CAMERA_ERROR_KINDS)})"
                )
            if not values:
                raise FieldError(f"camera_errors.{kind}", "give at least one value")


@dataclass(frozen=True)
class Thresholds:
    """What a suite must reach for exit code 0. Unset thresholds are not checked."""

    min_success_rate: float | None = None
    #: Per phase name: the minimum fraction of trials whose phase succeeded.
    min_phase_success: dict[str, float] = field(default_factory=dict)
    #: Column trials: minimum mean terminated level per terrain (or for all when the key is "all").
    min_mean_terminated_level: dict[str, float] = field(default_factory=dict)
    #: Estimator quality: maximum RMSE per estimate name (v_hat m/s, foot_clearance m, height_map m).
    max_estimate_rmse: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Suite:
    name: str
    groups: list[TrialGroup]
    description: str = ""
    seed: int = 0
    #: Table II ranges with overrides; set ``randomise: false`` on a group for nominal dynamics.
    randomisation: RandomisationRanges = field(default_factory=RandomisationRanges)
    thresholds: Thresholds = field(default_factory=Thresholds)

    def __post_init__(self) -> None:
        if not self.groups:
            raise FieldError("groups", "a suite needs at least one group")
        names = [g.name for g in self.groups]
        if len(set(names)) != len(names):
            raise FieldError("groups", "group names must be unique")


def available_suites() -> list[str]:
    return sorted(p.stem for p in SUITES_DIR.glob("*.yaml"))


def load_suite(name_or_path: str | Path) -> Suite:
    """A suite by name (``smoke`` -> ``scenarios/suites/smoke.yaml``) or by file path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = SUITES_DIR / f"{name_or_path}.yaml"
        if not path.exists():
            raise UserError(f"unknown suite {name_or_path!r} (known: {', '.join(available_suites())})")
    return build(Suite, read_yaml(path), str(path))


def with_overrides(
    suite: Suite, *, robots: int | None = None, variants: int | None = None, seed: int | None = None
) -> Suite:
    """The suite with robots per point, terrain variants (columns) or the base seed replaced on every group."""
    groups = [
        replace(
            g,
            robots=robots if robots is not None else g.robots,
            variants=variants if variants is not None else g.variants,
        )
        for g in suite.groups
    ]
    return replace(suite, groups=groups, seed=suite.seed if seed is None else seed)


def _error_points(group: TrialGroup) -> list[tuple[str | None, float, CameraErrors]]:
    if not group.camera_errors:
        return [(None, 0.0, CameraErrors())]
    return [
        (kind, float(v), CameraErrors(**{kind: float(v)}))
        for kind, values in group.camera_errors.items()
        for v in values
    ]


def trial_seed(suite_seed: int, index: int) -> int:
    """Seed of trial ``index`` of a suite (a pure function: the same whatever the number of workers)."""
    return int(suite_seed) * 1_000_003 + index


def expand(suite: Suite) -> list[TrialSpec]:
    """Every trial of the suite, in a fixed order (group, terrain, level, variant, camera error, robot)."""
    specs: list[TrialSpec] = []
    for group in suite.groups:
        for kind in group.terrains:
            levels = [1] if (kind == "flat" or group.column) else group.levels
            for level in levels:
                for variant in range(group.variants):
                    terrain = TerrainRef(
                        kind=kind, level=level, column=group.column and kind != "flat", variant=variant
                    )
                    for err_kind, err_value, errors in _error_points(group):
                        for robot in range(group.robots):
                            seed = trial_seed(suite.seed, len(specs))
                            rand = (
                                draw(seed, suite.randomisation)
                                if group.randomise
                                else draw(seed, RandomisationRanges.none())
                            )
                            labels: dict[str, Any] = {
                                "group": group.name,
                                "terrain": kind,
                                "variant": variant,
                                "robot": robot,
                            }
                            if not terrain.column and kind != "flat":
                                labels["level"] = level
                            if err_kind is not None:
                                labels["camera_error"] = err_kind
                                labels["camera_error_value"] = err_value
                            name = f"{group.name}-{terrain.label}-v{variant}"
                            if err_kind is not None:
                                name += f"-{err_kind}{err_value:g}"
                            specs.append(
                                TrialSpec(
                                    suite=suite.name,
                                    name=f"{name}-r{robot}",
                                    seed=seed,
                                    terrain=terrain,
                                    phases=list(group.phases),
                                    randomisation=rand,
                                    camera_errors=errors,
                                    termination=group.termination,
                                    settle_s=group.settle_s,
                                    labels=labels,
                                )
                            )
    return specs
