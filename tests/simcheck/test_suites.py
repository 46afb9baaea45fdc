"""Suites: the shipped ones load and expand, expansion is pure, bad files name the field."""

from __future__ import annotations

import pytest

from pie_deploy.errors import ConfigError, UserError
from pie_deploy.simcheck.suites import available_suites, expand, load_suite, with_overrides


def test_shipped_suites_load_and_expand():
    assert {"smoke", "paper-table3", "levels", "camera-errors"} <= set(available_suites())
    smoke = expand(load_suite("smoke"))
    assert len(smoke) == 1
    (s,) = smoke
    assert [p.name for p in s.phases] == ["stand", "walk"]
    assert s.phases[0].duration_s == 5.0 and s.phases[0].command == (0.0, 0.0, 0.0)
    assert s.phases[1].command[0] == 0.5 and s.phases[1].distance_m == 3.0
    table3 = load_suite("paper-table3")
    specs = expand(with_overrides(table3, robots=3, variants=2))
    assert len(specs) == 3 * 2 * 3  # terrains x columns x robots
    assert all(s.terrain.column for s in specs)
    assert {s.terrain.kind for s in specs} == {"gap", "stairs", "step"}
    levels = expand(load_suite("levels"))
    assert {(s.terrain.kind, s.terrain.level) for s in levels} == {
        (k, lv) for k in ("step", "gap", "stairs", "hurdle", "ramp") for lv in range(1, 11)
    }
    cam = expand(with_overrides(load_suite("camera-errors"), robots=1))
    assert {s.labels["camera_error"] for s in cam} == {
        "displacement_x",
        "position_noise",
        "pitch_noise_deg",
        "depth_noise_std",
        "salt_pepper_prob",
    }
    assert all(s.terrain.level == 10 for s in cam)
    # One error kind at a time.
    assert all(sum(1 for v in vars(s.camera_errors).values() if v) <= 1 for s in cam)


def test_expansion_is_a_pure_function_of_the_suite():
    suite = with_overrides(load_suite("paper-table3"), robots=2, variants=1)
    a, b = expand(suite), expand(suite)
    assert a == b
    assert len({s.seed for s in a}) == len(a)
    assert len({s.randomisation.friction for s in a}) == len(a)
    assert expand(with_overrides(suite, seed=1))[0].seed != a[0].seed


def test_bad_suite_file_names_the_field(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("name: bad\ngroups:\n  - name: g\n    terrains: [lava]\n    phases: []\n")
    with pytest.raises(ConfigError, match=r"groups\[0\].terrains"):
        load_suite(path)
    with pytest.raises(UserError, match="unknown suite"):
        load_suite("no-such-suite")


def test_levels_and_terrains_restrict_a_suite():
    from pie_deploy.simcheck.suites import parse_levels

    assert parse_levels("1-3") == [1, 2, 3] and parse_levels("2") == [2] and parse_levels("1-2,5") == [1, 2, 5]
    for bad in ("0", "3-1", "1-11", "x", "", "1.5"):
        with pytest.raises(UserError, match="--level"):
            parse_levels(bad)
    levels = expand(with_overrides(load_suite("levels"), terrains=["step", "stairs"], levels=[1, 2, 3]))
    assert {(s.terrain.kind, s.terrain.level) for s in levels} == {
        (k, lv) for k in ("step", "stairs") for lv in (1, 2, 3)
    }
    cam = expand(with_overrides(load_suite("camera-errors"), robots=1, levels=[5]))
    assert {s.terrain.level for s in cam} == {5} and {s.labels["level"] for s in cam} == {5}
    with pytest.raises(UserError, match="no group runs terrain lava"):
        with_overrides(load_suite("levels"), terrains=["lava"])
