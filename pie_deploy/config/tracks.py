"""Terrain track files: ``scenarios/terrains/<name>.yaml`` or a path, loaded into :class:`hal.sim.terrain.TrackFile`
and built into a :class:`hal.sim.terrain.Terrain`."""

from __future__ import annotations

from pathlib import Path

from hal.sim.terrain import Terrain, TrackFile, track_from_file
from pie_deploy.config.resources import terrains_dir
from pie_deploy.config.schema import build, read_yaml
from pie_deploy.errors import UserError

TERRAINS_DIR = terrains_dir()


def load_track(name_or_path: str | Path) -> Terrain:
    """A track from a YAML file, or by name from ``scenarios/terrains/<name>.yaml``. Raises
    :class:`~pie_deploy.errors.ConfigError` naming the file and field for a bad file, :class:`UserError` for an
    unknown name."""
    return track_from_file(load_track_file(name_or_path))


def load_track_file(name_or_path: str | Path, base_dir: Path | None = None) -> TrackFile:
    """The track file by name (``scenarios/terrains/<name>.yaml``) or path (a relative path is looked for in
    ``base_dir`` first, e.g. beside the suite that names it, then from the working directory)."""
    path = Path(name_or_path)
    if path.suffix not in (".yaml", ".yml"):
        path = TERRAINS_DIR / f"{name_or_path}.yaml"
        if not path.exists():
            known = ", ".join(list_tracks()) or "none"
            raise UserError(f"unknown terrain {name_or_path!r} (known: {known}; or give a .yaml path)")
    elif base_dir is not None and not path.is_absolute() and (base_dir / path).exists():
        path = base_dir / path
    return build(TrackFile, read_yaml(path), str(path))


def list_tracks() -> list[str]:
    """Names of the tracks shipped in ``scenarios/terrains/``."""
    return sorted(p.stem for p in TERRAINS_DIR.glob("*.yaml"))
