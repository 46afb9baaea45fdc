"""The student's ray caster against the trials': one 106 x 60 frame of training terrain, in one process.

`hal.sim.camera.RayCaster` (``mj_multiRay``, culled by blocks; what the trials cast with) against
`hal.sim.grid_caster.GridCaster` (compiled, what the training student's renderers cast with), on the same models
from the same poses, alternately, after checking that every in-range distance and every hit agrees bit for bit.
Terrains: training patches drawn as the shipped teacher's configuration draws them (staircases, single steps,
rough tiles; levels 0-10), and the built-in tracks of every kind (levels 2, 5, 8). Figures: the median time a
frame of each caster over the rounds, and their ratio (the grid caster's speed-up). ``--short`` (CI): 3 patches,
2 poses, the agreement checked, no timing.

    python benchmarks/bench_ray_caster.py [--patches 48] [--poses 8] [--rounds 5] [--short]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numpy as np

from hal.geometry import rpy_to_matrix
from hal.sim.camera import DepthRenderer
from hal.sim.terrain import KINDS, build_track, draw_patch, patch_terrain
from pie_deploy.config.profile import load_profile
from pie_deploy.train.config import TerrainConfig

#: The shipped teacher's patch mix (`policies/checkpoints/pie_teacher.pt`: staircases, half of them single steps).
PATCHES = TerrainConfig(size=7.0, stairs_p=0.7, step_share=0.5, max_level=10)


def _poses(rng: np.random.Generator, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Torso poses about a patch's centre or a track's start: 0.25-0.45 m up, heading any way, tilted a little."""
    out = []
    for _ in range(n):
        pos = np.array([rng.uniform(-1.0, 2.0), rng.uniform(-0.5, 0.5), rng.uniform(0.25, 0.45)])
        rpy = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.2, 0.2), rng.uniform(-np.pi, np.pi)])
        out.append((pos, rpy_to_matrix(rpy[None])[0]))
    return out


def _time(cast, poses: list[tuple[np.ndarray, np.ndarray]]) -> float:
    t0 = time.perf_counter()
    for origin, rot in poses:
        cast(origin, rot)
    return (time.perf_counter() - t0) / len(poses)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--patches", type=int, default=48, help="training patches (1-1000)")
    ap.add_argument("--poses", type=int, default=8, help="poses a terrain (1-100)")
    ap.add_argument("--rounds", type=int, default=5, help="alternating rounds (1-50)")
    ap.add_argument("--short", action="store_true", help="CI: 3 patches, 2 poses, checks only, no timing")
    args = ap.parse_args(argv)
    if args.short:
        args.patches, args.poses, args.rounds = 3, 2, 1
    for name, value, top in (("--patches", args.patches, 1000), ("--poses", args.poses, 100),
                             ("--rounds", args.rounds, 50)):  # fmt: skip
        if not 1 <= value <= top:
            ap.error(f"{name} must be 1-{top}, got {value}")
    profile = load_profile()
    rng = np.random.default_rng(0)
    terrains = {
        "patches": [patch_terrain(draw_patch(int(rng.integers(0, 11)), PATCHES, rng)[0], PATCHES)
                    for _ in range(args.patches)],
        "tracks": [build_track(kind, level) for kind in KINDS for level in (2, 5, 8)],
    }  # fmt: skip
    problems, figures = [], {}
    for group, items in terrains.items():
        cases = []
        for terrain in items:
            mj = DepthRenderer(profile.camera, terrain)
            grid = DepthRenderer(profile.camera, mj._ray_model, grid_caster=True)
            if grid._grid is None:
                problems.append(f"{group}: the grid caster did not take a box-and-plane terrain")
                continue
            poses = [mj.ray_pose(p, r) for p, r in _poses(rng, args.poses)]
            for origin, rot in poses:
                d1, g1 = (a.copy() for a in mj.cast(origin, rot))
                d2, g2 = grid.cast(origin, rot)
                seen = (g1 >= 0) & (d1 * mj.caster.cos <= mj.max_range)
                if not (np.array_equal(g1, g2) and np.array_equal(d1[seen], d2[seen])):
                    problems.append(f"{group}: the casters disagree on a frame of {terrain.name}")
            cases.append((mj, grid, poses))
        rounds: dict[str, list[float]] = {"mujoco": [], "grid": []}
        for _ in range(args.rounds):
            for name, idx in (("mujoco", 0), ("grid", 1)):
                rounds[name].append(statistics.mean(_time(c[idx].cast, c[2]) for c in cases))
        figures[group] = {"terrains": len(cases), "frames_checked": len(cases) * args.poses,
                          "mujoco_ms": 1e3 * statistics.median(rounds["mujoco"]),
                          "grid_ms": 1e3 * statistics.median(rounds["grid"])}  # fmt: skip
        figures[group]["speed_up"] = figures[group]["mujoco_ms"] / figures[group]["grid_ms"]
    for p in problems:
        print(f"FAILED: {p}")
    if args.short:
        if not problems:
            done = ", ".join(f"{g} {f['frames_checked']} frames" for g, f in figures.items())
            print(f"short: the grid caster's distances and hits are mj_multiRay's on {done}: ok")
        return 1 if problems else 0
    print(json.dumps(figures))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
