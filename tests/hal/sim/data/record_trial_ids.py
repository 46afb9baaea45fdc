"""Record a digest of the trial ids of every shipped suite and of a suite over every shipped track file, as the
reference that ``test_terrain_geoms.py`` compares against (the ids encode each trial's whole spec, terrain
included). Run at the commit the file names (3f931ab) with that checkout first on ``PYTHONPATH``::

    PYTHONPATH=<checkout of 3f931ab> python tests/hal/sim/data/record_trial_ids.py \
        tests/hal/sim/data/trial_ids_3f931ab.json
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys

from pie_deploy.config.tracks import load_track_file
from pie_deploy.simcheck.suites import Suite, TrialGroup, expand, load_suite
from pie_deploy.simcheck.trial.spec import Phase, trial_id

#: The suites and track files of 3f931ab (new ones have no ids to keep).
SUITES = ("camera-errors", "levels", "paper-table3", "paper-table3-full", "smoke", "smoke-randomised")
TRACKS = ("flat", "gap_column", "hurdle_column", "mixed", "ramp_column", "stairs_column", "step_column")


def track_suite() -> Suite:
    """Every shipped track file, two robots each."""
    files = [load_track_file(name) for name in TRACKS]
    group = TrialGroup(name="tracks", phases=[Phase(name="go", command=[0.5, 0.0, 0.0], duration_s=5.0)],
                       track_files=files, robots=2)  # fmt: skip
    return Suite(name="tracks", groups=[group])


def without_heading_hold(spec):
    """``spec`` with no phase holding heading (``Phase.heading_gain`` 0, where the field exists): the trial as it
    was before a suite was told to hold heading on purpose."""
    if not any(f.name == "heading_gain" for f in dataclasses.fields(Phase)):
        return spec
    return dataclasses.replace(spec, phases=[dataclasses.replace(p, heading_gain=0.0) for p in spec.phases])


def digests(heading_hold: bool = True) -> dict[str, str]:
    """Digest of each suite's trial ids; ``heading_hold`` False: every trial's phases without a heading hold."""
    suites = {name: load_suite(name) for name in SUITES} | {"tracks": track_suite()}
    out = {}
    for name, suite in suites.items():
        ids = [trial_id(spec if heading_hold else without_heading_hold(spec)) for spec in expand(suite)]
        out[name] = f"{len(ids)}:" + hashlib.sha256("\n".join(ids).encode()).hexdigest()
    return out


if __name__ == "__main__":
    with open(sys.argv[1], "w") as f:
        json.dump(digests(), f, indent=1)
        f.write("\n")
