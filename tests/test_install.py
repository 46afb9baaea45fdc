"""Reproducible installs: constraints.txt pins every dependency pyproject.toml names, inside its range."""

from __future__ import annotations

import re
import tomllib

from packaging.markers import Marker, default_environment
from packaging.requirements import Requirement

from tests.support.paths import REPO


def _pins() -> dict[str, tuple[str, str]]:
    """name -> (version, marker) of each line of constraints.txt."""
    pins = {}
    for line in (REPO / "constraints.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            m = re.fullmatch(r"([A-Za-z0-9_.-]+)==([^ ;]+)\s*(?:;\s*(.*))?", line)
            assert m, f"constraints.txt: not a pin: {line!r}"
            pins[m[1].lower().replace("_", "-")] = (m[2], m[3] or "")
    return pins


def test_constraints_pin_every_dependency_within_its_range():
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    wanted = list(project["dependencies"]) + [r for extra in project["optional-dependencies"].values() for r in extra]
    pins = _pins()
    env = {**default_environment(), "python_full_version": "3.11.0", "python_version": "3.11"}
    for text in wanted:
        req = Requirement(text)
        name = req.name.lower().replace("_", "-")
        if name == "pie-deploy":  # the project's own extras
            continue
        assert name in pins, f"{name} ({text}) is not pinned: run scripts/lock.sh"
        version, _ = pins[name]
        assert req.specifier.contains(version, prereleases=True), f"{name}=={version} is outside {text}"
    # each runtime pin applies on the robot's computer (Linux aarch64, CPython 3.11)
    robot = {**env, "platform_machine": "aarch64", "sys_platform": "linux", "platform_system": "Linux"}
    for text in project["dependencies"]:
        name = Requirement(text).name.lower().replace("_", "-")
        marker = pins[name][1]
        assert not marker or Marker(marker).evaluate(robot), f"{name}: pinned only where {marker}"
