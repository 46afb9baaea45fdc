"""A small suite for executor tests: ``robots`` randomised robots standing ``seconds`` on flat ground (one trial
each, a fixed length whatever the policy does when it holds the stand pose)."""

from __future__ import annotations

from pathlib import Path

STAND_SUITE = """name: stand
groups:
  - name: stand
    terrains: [flat]
    robots: {robots}
    phases:
      - {{name: stand, command: [0.0, 0.0, 0.0], duration_s: {seconds}, goal: survive}}
"""


def write_stand_suite(folder: Path, robots: int = 4, seconds: float = 2.0) -> Path:
    path = folder / "stand.yaml"
    path.write_text(STAND_SUITE.format(robots=robots, seconds=seconds))
    return path


def stand_specs(folder: Path, policy: Path, card: Path | None, robots: int = 4, seconds: float = 2.0) -> list:
    from pie_deploy.simcheck.suites import expand, load_suite

    suite = load_suite(write_stand_suite(folder, robots, seconds))
    return [s.with_policy(policy, card) for s in expand(suite)]
