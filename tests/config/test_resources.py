"""Package data: the shipped policies, scenarios and base profile are found through importlib.resources, and a wheel
carries every file of the top-level folders they come from."""

from __future__ import annotations

import re
import subprocess
import sys
import zipfile
from pathlib import Path

from pie_deploy.config import profile, resources, tracks
from pie_deploy.simcheck import suites
from tests.support.paths import REPO

SOURCES = ("policies", "scenarios", "calibration")
#: Files of those folders that stay out of the wheel: training checkpoints (resumable training state, never run).
TRAINING_ONLY = {".pt"}


def test_the_packaged_folders_are_the_top_level_sources():
    for name in SOURCES:
        assert resources.data_dir(name).resolve() == (REPO / name).resolve()
    assert resources.default_sim_policy().is_file()
    assert resources.default_sim_policy().name == resources.DEFAULT_SIM_POLICY


def test_every_lookup_goes_through_resources():
    assert resources.base_profile_path() == profile.DEFAULT_PROFILE_PATH and profile.DEFAULT_PROFILE_PATH.is_file()
    assert resources.terrains_dir() == tracks.TERRAINS_DIR and "mixed" in tracks.list_tracks()
    assert resources.suites_dir() == suites.SUITES_DIR and (suites.SUITES_DIR / "smoke.yaml").is_file()
    # no other module finds these folders relative to its own file
    folder = re.compile(r"""["'](policies|scenarios|calibration)["']""")
    offenders = []
    for path in [*(REPO / "pie_deploy").rglob("*.py"), *(REPO / "hal").rglob("*.py")]:
        text = path.read_text()
        if path.name != "resources.py" and "__file__" in text and folder.search(text):
            offenders.append(str(path.relative_to(REPO)))
    assert offenders == []


def test_the_wheel_carries_every_packaged_file(tmp_path: Path):
    build = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path)]
    proc = subprocess.run([*build, str(REPO)], capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr
    (wheel,) = tmp_path.glob("pie_deploy-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for name in SOURCES:
        for f in (REPO / name).rglob("*"):
            if f.is_file() and f.suffix not in TRAINING_ONLY:
                assert f"pie_deploy/_data/{f.relative_to(REPO)}" in names, f
    assert not [n for n in names if Path(n).suffix in TRAINING_ONLY]
    assert "hal/sim/lite3.xml" in names
