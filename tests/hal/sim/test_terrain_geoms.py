"""The one terrain generator keeps what 3f931ab built: every built-in kind and level, every column and every shipped
track file compiles to the very geoms it did, seeded training patches draw the very tiles, and every shipped suite
expands to the very trial ids (recorded by the scripts in ``data/`` at 3f931ab). Proportions (`Shape`) change
only the segments they name."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from hal.errors import FieldError
from hal.sim.terrain import (
    STAIR_LANDING,
    SegmentSpec,
    Shape,
    TrackFile,
    build_track,
    chain,
    size_for_level,
    track_from_file,
)

DATA = Path(__file__).parent / "data"


def _script(name: str):
    spec = importlib.util.spec_from_file_location(name, DATA / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def recorded():
    with np.load(DATA / "terrain_geoms_3f931ab.npz") as data:
        return {k: data[k] for k in data.files}


def test_every_recorded_terrain_compiles_to_the_same_geoms(recorded):
    record = _script("record_terrain_geoms")
    now = {}
    from hal.sim.terrain import KINDS, LEVELS, build_column
    from pie_deploy.config.tracks import list_tracks, load_track

    for kind in KINDS:
        for level in LEVELS:
            now[f"track/{kind}/{level}"] = record.geoms(build_track(kind, level))
        now[f"column/{kind}"] = record.geoms(build_column(kind))
    for name in list_tracks():
        if f"file/{name}" in recorded:  # files added since have nothing to keep
            now[f"file/{name}"] = record.geoms(load_track(name))
    now.update(record.patches())
    missing = sorted(set(recorded) - set(now))
    assert not missing, f"no longer built: {missing}"
    assert len(now) == len(recorded) >= 100
    for key, geoms in recorded.items():
        np.testing.assert_array_equal(now[key], geoms, err_msg=key)  # bit for bit


#: Suites changed on purpose since the recording, and how: they hold the track's heading over their long columns
#: (``Phase.heading_gain``); with the hold taken out again their ids are the recorded ones.
HOLD_HEADING = ("paper-table3", "paper-table3-full")


def test_the_shipped_suites_keep_their_trial_ids():
    """A deliberate change to a shipped suite changes its ids: re-record with data/record_trial_ids.py (its
    docstring) and say so, or name the change here; a terrain change must not."""
    expected = json.loads((DATA / "trial_ids_3f931ab.json").read_text())
    script = _script("record_trial_ids")
    now = script.digests()
    changed = sorted(name for name in expected if now[name] != expected[name])
    assert changed == sorted(HOLD_HEADING)
    assert script.digests(heading_hold=False) == expected  # only the heading hold differs, terrains and all else not


def _top_profile(terrain, x: np.ndarray) -> np.ndarray:
    return terrain.height_at(x, np.zeros_like(x))


def test_stairs_take_their_step_count_and_tread():
    rise = size_for_level("stairs", 4)
    t = chain([("stairs", 4, rise, Shape(stair_count=8, tread=0.45))], approach=1.5)
    seg = t.segments[0]
    assert len(seg.boxes) == 8
    assert seg.obstacle_end - seg.obstacle_start == pytest.approx(2 * 7 * 0.45 + STAIR_LANDING)
    x = seg.obstacle_start + 0.45 * (np.arange(8) + 0.5)  # the middle of each tread going up
    np.testing.assert_allclose(_top_profile(t, x), rise * (np.arange(8) + 1))


def test_a_step_block_takes_its_length_and_a_segment_its_approach_and_landing():
    t = chain([("step", 4, 0.3, Shape(length=0.3, approach=4.0, landing=0.5)), ("gap", 3, 0.3)], landing=1.5)
    step, gap = t.segments
    assert (step.obstacle_start, step.obstacle_end, step.x_end) == pytest.approx((4.0, 4.3, 4.8))
    assert gap.obstacle_start == pytest.approx(4.8 + 1.5)  # the next segment keeps the track's approach
    assert _top_profile(t, np.array([4.15, 4.35]))[0] == pytest.approx(0.3)
    assert _top_profile(t, np.array([4.35]))[0] == pytest.approx(0.0)


def test_gaps_with_short_landings_in_a_track_file():
    spec = TrackFile(
        name="gaps",
        segments=[SegmentSpec(kind="gap", level=4)] * 3,
        shapes=[Shape(landing=0.5), Shape(segment=1, approach=0.0), Shape(segment=2, approach=0.0)],
    )
    t = track_from_file(spec)
    pits = [s.pit for s in t.segments]
    assert pits[1][0] - pits[0][1] == pytest.approx(0.5)  # the platform between two pits is the landing
    assert pits[2][0] - pits[1][1] == pytest.approx(0.5)
    x = np.array([(pits[0][1] + pits[1][0]) / 2, (pits[0][0] + pits[0][1]) / 2])
    np.testing.assert_allclose(_top_profile(t, x), [0.0, -1.0])
    assert spec.shape(1) == Shape(approach=0.0, landing=0.5)
    # no shapes: the track of 3f931ab
    plain = TrackFile(name="gaps", segments=[SegmentSpec(kind="gap", level=4)] * 3)
    assert [s.pit for s in track_from_file(plain).segments] == [s.pit for s in chain([("gap", 4, 0.4)] * 3).segments]


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"stair_count": 0}, "stair_count"), ({"tread": 0.0}, "tread"), ({"length": float("nan")}, "length"),
     ({"approach": -1.0}, "approach"), ({"landing": float("inf")}, "landing"), ({"segment": -1}, "segment")],
)  # fmt: skip
def test_bad_proportions_name_their_field(kwargs, field):
    with pytest.raises(FieldError) as err:
        Shape(**kwargs)
    assert err.value.field == field


def test_a_shape_for_a_segment_the_track_lacks_is_refused():
    with pytest.raises(FieldError):
        TrackFile(name="t", segments=[SegmentSpec(kind="step", level=1)], shapes=[Shape(segment=1, length=0.5)])
