"""Pricing a suite before it runs: a spread sample, core-hours and wall time, the full Table III preset."""

from __future__ import annotations

import pytest

from pie_deploy.simcheck.execution.estimate import estimate_cost, sample_indices
from pie_deploy.simcheck.suites import expand, load_suite, with_overrides


def test_the_full_table_iii_preset_is_the_papers_count_and_prices_itself_first():
    suite = load_suite("paper-table3-full")
    assert suite.estimate_sample > 0
    (group,) = suite.groups
    assert (group.variants, group.robots, sorted(group.terrains)) == (40, 100, ["gap", "stairs", "step"])
    assert group.column and group.phases[0].duration_s == 90.0


def test_the_sample_spreads_over_terrains_and_the_suite():
    specs = expand(with_overrides(load_suite("paper-table3"), robots=4, variants=2))  # 3 terrains x 8
    picked = sample_indices(specs, 6)
    assert len(picked) == 6 and picked == sorted(set(picked))
    assert {specs[i].terrain.kind for i in picked} == {"gap", "stairs", "step"}
    assert len({specs[i].terrain.variant for i in picked}) == 2  # not only the first column of each terrain
    assert sample_indices(specs[:2], 6) == [0, 1]


def test_core_hours_and_wall_time_scale_from_the_measured_trials():
    from types import SimpleNamespace

    sample = [SimpleNamespace(wall_s=w, sim_time_s=30.0) for w in (2.0, 4.0)]
    est = estimate_cost(12_000, sample, workers=100, executor="ray")
    assert est.core_hours == pytest.approx(12_000 * 3.0 / 3600) and est.wall_hours == pytest.approx(0.1)
    assert "10 core-hours" in est.line() and "6 min on 100 ray workers" in est.line()
    with pytest.raises(ValueError):
        estimate_cost(10, [], workers=1, executor="pool")
