"""The identified drive as a profile override (``sim.*`` keys, SDK order) and as rows for the terminal table."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from pie_deploy.sysid.fit import FitResult
from pie_deploy.sysid.replay import GROUPS, LEGS, DriveParams

#: Parameter name -> (unit, digits) for the table and the override's comments.
UNITS = {
    "armature": ("kg m^2", 5),
    "damping": ("N m s/rad", 4),
    "frictionloss": ("N m", 4),
    "motor_strength": ("", 4),
    "delay_s": ("s", 5),
}


def override_dict(params: DriveParams) -> dict[str, Any]:
    """The ``sim`` keys SimRobot reads (per joint, SDK order: the group values repeated for each leg)."""

    def per_joint(values: tuple[float, float, float]) -> list[float]:
        return [round(float(v), 6) for v in values] * LEGS

    return {
        "sim": {
            "joint_armature": per_joint(params.armature),
            "joint_damping": per_joint(params.damping),
            "joint_frictionloss": per_joint(params.frictionloss),
            "motor_strength": round(float(params.motor_strength), 6),
            "system_delay_s": round(float(params.delay_s), 6),
        }
    }


def rows(result: FitResult) -> list[tuple[str, str, str, float, float, float]]:
    """(parameter, group, unit, start, identified, std) per fitted value."""
    out = []
    for name, (unit, _) in UNITS.items():
        values, stds, starts = (getattr(p, name) for p in (result.params, result.std, result.start))
        if isinstance(values, tuple):
            out.extend((name, g, unit, s0, v, sd) for g, v, sd, s0 in zip(GROUPS, values, stds, starts))
        else:
            out.append((name, "all", unit, float(starts), float(values), float(stds)))
    return out


def write_override(path: str | Path, result: FitResult) -> Path:
    """Write the override with a header saying where it came from, how well it fits, and each uncertainty."""
    path = Path(path)
    lines = [
        "# Drive parameters identified by pie-deploy sysid (layer on calibration/lite3.yaml with --profile).",
        f"# From {len(result.bags)} bag(s), {result.periods} control periods: {', '.join(result.bags)}",
        f"# Joint-angle RMS replay vs measured: {result.rms_start_rad:.3g} rad at the start, "
        f"{result.rms_rad:.3g} rad identified ({result.iterations} iterations, {result.replays} replays).",
        "# One standard deviation per parameter (HipX, HipY, Knee):",
    ]
    for name, group, unit, _, value, std in rows(result):
        digits = UNITS[name][1]
        lines.append(f"#   {name:<14} {group:<5} {value:.{digits}f} +- {std:.{digits}f} {unit}".rstrip())
    text = "\n".join(lines) + "\n" + yaml.safe_dump(override_dict(result.params), sort_keys=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path
