"""``pie-deploy train``: train a reference policy in the project's own simulator (optional extra ``train``)."""

from __future__ import annotations

from pathlib import Path

import typer

from hal.sim.terrain import MAX_TRACK_CHAIN
from pie_deploy.errors import UserError
from pie_deploy.grammar import TrainStage, check_number, check_output, check_seed
from pie_deploy.output import ok

#: Highest ``--max-level``: 1 m stairs, 0.4 m rough tiles; far beyond what the robot's legs reach.
MAX_LEVEL = 40


def train_command(
    stage: TrainStage = typer.Argument(
        ..., help="blind (PPO walker), teacher (PPO with a privileged height map) or pie (the PIE student, DAgger)."
    ),
    out: Path = typer.Option(..., "--out", help="Run directory: checkpoint.pt, train.log, curves.png, the .onnx."),
    steps: int | None = typer.Option(
        None, "--steps", help="Total policy steps over all robots (default: blind 50M, teacher 30M, pie 2M)."
    ),
    envs: int | None = typer.Option(
        None, "--envs", help="Simulated robots stepped together (default: blind and teacher 512, pie 32)."
    ),
    seed: int | None = typer.Option(None, "--seed", help="Seed of a new run (default 0; a resumed run keeps its own)."),
    resume: Path | None = typer.Option(None, "--resume", help="Checkpoint (.pt) or run directory to continue."),
    teacher: Path | None = typer.Option(
        None, "--teacher", help="pie: the teacher's PPO checkpoint (default: the blind walker's)."
    ),
    flat_teacher: Path | None = typer.Option(
        None, "--flat-teacher", help="pie: a blind walker's PPO checkpoint that labels the robots off the staircases."
    ),
    teacher_for: list[str] | None = typer.Option(
        None, "--teacher-for", help="pie, new or resumed: KIND=CHECKPOINT, a privileged specialist that labels the "
        "robots on that kind's tracks (step, gap, stairs or hurdle) instead of --teacher; repeat for several kinds "
        "(on a resumed run these replace all of its specialists).",
    ),
    step_share: float | None = typer.Option(
        None, "--step-share",
        help="teacher, pie: share 0-1 of the staircase patches that are single steps instead (default 0).",
    ),
    max_level: int | None = typer.Option(
        None, "--max-level",
        help="Highest terrain curriculum level 0-40, stairs rise 0.025 m per level (default: blind 4, teacher 10, "
        "pie its teacher's).",
    ),
    end_past: float | None = typer.Option(
        None, "--end-past", help="teacher, pie: metres from the spawn where an episode on a staircase or step ends as "
        "a success (at least 2.5, the curriculum's promotion distance; default: none, episodes run to their time "
        "limit).",
    ),
    step_spread: int | None = typer.Option(
        None, "--step-spread", help="teacher, pie: a single step's rise lies 1 to 1 + K tiles (0.5 m each) from the "
        "spawn, drawn per patch (K 0-2, so that its drop is within the 2.5 m promotion distance; default 0).",
    ),
    redraw_top: bool | None = typer.Option(
        None, "--redraw-top/--keep-top", help="A robot promoted from the top curriculum level goes to a random level "
        "(legged_gym's rule) or stays (default for a new run; a resumed run keeps its own).",
    ),
    tracks: float | None = typer.Option(
        None, "--tracks", help="teacher, pie: share 0-1 of the patches above level 0 that are tracks from the trials' "
        "generator (a step, gap, staircase or hurdle with its proportions drawn per patch; TerrainConfig.track_p).",
    ),
    recipe: str | None = typer.Option(
        None, "--recipe", help="teacher, a new run: stairs (the shipped pie_teacher.pt's, default) or parkour (from "
        "it: the trials' step, gap, stairs and hurdle tracks with a per-kind curriculum to level 10 and the parkour "
        "reward terms; see train.stages.parkour_teacher_config).",
    ),
    kinds: str | None = typer.Option(
        None, "--kinds", help="teacher, pie: the track kinds drawn, comma-separated of step, gap, stairs, hurdle "
        "(default: all four; one kind trains a specialist).",
    ),
    init_from: Path | None = typer.Option(
        None, "--init-from", help="a new run: blind, teacher: the actor and critic start from this PPO checkpoint "
        "(default: the stage's own start; inputs it lacks at zero weight); pie: the whole student starts from "
        "another student's (train pie) exported weights, new teachers labelling it.",
    ),
    realsense: float | None = typer.Option(
        None, "--realsense", help="pie, a new run: the student's depth through the RealSense D435 error model "
        "(stereo shadow, invalid edges, minimum range, z^2 noise times this factor 0-10; default 0: the ideal "
        "camera), as the levels-realsense suite shows it.",
    ),
    realsense_share: float | None = typer.Option(
        None, "--realsense-share", help="pie with --realsense, new or resumed: the chance 0-1 that a robot's camera "
        "on a new patch has the RealSense errors, else the ideal camera (default 1: every camera), so that the "
        "student walks with either.",
    ),
    revisit: float | None = typer.Option(
        None, "--revisit", help="teacher, pie, new or resumed: share 0-1 of a robot's patches drawn at a lower level "
        "than its own (its level stays), so that a climbing curriculum keeps the easy obstacles (default 0).",
    ),
    size_jitter: float | None = typer.Option(
        None, "--size-jitter", help="teacher, pie, new or resumed: a track's obstacle drawn between its level's size "
        "and the level below's, up to this share 0-1 of the difference (default 0: the trials' sizes).",
    ),
    track_chain: int | None = typer.Option(
        None, "--track-chain", help=f"teacher, pie, new or resumed: a track chains 1 to this many obstacles of its "
        f"kind and level (1-{MAX_TRACK_CHAIN}, drawn per patch), each after the first right after the previous one's "
        "landing with no run-up (default 1), as the proportions suite's gap chain.",
    ),
    track_torso: str | None = typer.Option(
        None, "--track-torso", help="teacher, pie, new or resumed: what a torso contact does on a track: end (the "
        "episode ends as a fall, as a trial's body collision; default) or penalty (it counts in the collision "
        "penalty instead, as the parkour lineage trains: a climber may graze a step's edge while it learns).",
    ),
    seq_len: int | None = typer.Option(
        None, "--seq-len", help="pie, new or resumed: the steps a DAgger update back-propagates through the GRU, "
        "2 to the rollout's 50 (default 25): the longest memory the student can learn, e.g. of a gap's edge after "
        "it left the camera's view.",
    ),
    batch_seqs: int | None = typer.Option(
        None, "--batch-seqs", help="pie, new or resumed: sequences per DAgger update, 1-1024 (default 16).",
    ),
    updates_per_iter: int | None = typer.Option(
        None, "--updates-per-iter", help="pie, new or resumed: DAgger updates (minibatches) per iteration, 1-64 "
        "(default 4); each rollout's samples are otherwise seen about half a time.",
    ),
    height_map_weight: float | None = typer.Option(
        None, "--height-map-weight", help="pie, new or resumed: the weight 0-100 of the height-map estimate's loss "
        "against the action's 1 (default 0.1): the student's map is where it must see a gap's pit.",
    ),
    focus: float | None = typer.Option(
        None, "--focus", help="pie, new or resumed: the share 0-1 of each DAgger update's sequences drawn around a "
        "moment near a track's obstacle (default 0: uniform); a pit is in the student's map for a second an episode.",
    ),
    learning_rate: float | None = typer.Option(
        None, "--learning-rate", help="pie, new or resumed: the student's Adam step size, 1e-6 to 1e-2 (default "
        "5e-4); a lower one late in a run lets its weights wander less between checkpoints.",
    ),
    entropy_coef: float | None = typer.Option(
        None, "--entropy-coef", help="blind, teacher, new or resumed: PPO's entropy bonus 0-0.1 (default 0.01; a "
        "lower one lets the action noise fall where a fine motion, a jump's take-off, needs it).",
    ),
    no_next_obs: bool = typer.Option(
        False, "--no-next-obs", help="pie, a new run: no successor-state estimate (the paper's PIE w/o o_hat_{t+1} "
        "ablation: the next-observation head is never trained); the card is named pie-sim-no-next-obs.",
    ),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show the progress bar."),
) -> None:
    """Train (or resume) a policy; checkpoints survive a kill; exports <out>/<policy>.onnx with its card."""
    check_number("--steps", steps, 1, 1e12)
    check_number("--envs", envs, 1, 65536)
    check_seed("--seed", seed)
    check_number("--step-share", step_share, 0.0, 1.0)
    check_number("--tracks", tracks, 0.0, 1.0)
    check_number("--max-level", max_level, 0, MAX_LEVEL)
    check_number("--end-past", end_past, 0.0, 100.0)
    check_number("--entropy-coef", entropy_coef, 0.0, 0.1)
    check_number("--revisit", revisit, 0.0, 1.0)
    check_number("--realsense", realsense, 0.0, 10.0)
    check_number("--realsense-share", realsense_share, 0.0, 1.0)
    check_number("--size-jitter", size_jitter, 0.0, 1.0)
    check_number("--track-chain", track_chain, 1, MAX_TRACK_CHAIN)
    check_number("--batch-seqs", batch_seqs, 1, 1024)
    check_number("--updates-per-iter", updates_per_iter, 1, 64)
    check_number("--height-map-weight", height_map_weight, 0.0, 100.0)
    check_number("--focus", focus, 0.0, 1.0)
    check_number("--learning-rate", learning_rate, 1e-6, 1e-2)
    # --seq-len: its bound is the run's rollout length (DaggerConfig.steps_per_iter), checked in resolve_config
    # --step-spread: its bound comes from the terrain (train.stages.spread_steps), checked there before any work
    specialists = _kind_teachers(teacher_for or [])
    check_output("--out", out, directory=True)
    try:
        from pie_deploy.train.stages import resolve_config, run_stage
    except ImportError as exc:
        hint = "pip install 'pie-deploy[train]'"
        raise UserError(f"train needs the train extra ({exc.name} is missing): {hint}") from None
    cfg = resolve_config(TrainStage(stage).value, steps, envs, seed, resume, teacher, flat_teacher, step_share,
                         max_level, end_past, step_spread, redraw_top, tracks, recipe, no_next_obs=no_next_obs,
                         kinds=None if kinds is None else tuple(k.strip() for k in kinds.split(",")),
                         init_from=init_from, kind_teachers=specialists, entropy_coef=entropy_coef,
                         revisit_p=revisit, realsense=realsense, size_jitter=size_jitter, track_chain=track_chain,
                         track_torso=track_torso,
                         realsense_share=realsense_share, seq_len=seq_len, batch_seqs=batch_seqs,
                         updates_per_iter=updates_per_iter, learning_rate=learning_rate,
                         height_map_weight=height_map_weight, focus=focus)
    report = run_stage(cfg, out, resume=resume, progress=progress)
    r = report.result
    state = "stopped by signal" if r.stopped else "done"
    typer.echo(f"{state}: {r.iterations} iterations, {r.env_steps:,} env steps, {r.wall_s / 60:.1f} min; "
               f"checkpoint {out / 'checkpoint.pt'}")  # fmt: skip
    if report.onnx is not None and report.card is not None:
        typer.echo(f"wrote {report.onnx} (card {report.card.name!r}, parity {report.parity_max_abs:.2g})")
    ok(f"{state}: {r.iterations} iterations, {r.env_steps:,} env steps")


def _kind_teachers(values: list[str]) -> dict[str, Path]:
    """``--teacher-for KIND=CHECKPOINT`` values as {kind: path}; one line for a malformed or repeated one (the kinds
    and checkpoints themselves are checked against the teacher's run in `resolve_config`)."""
    out: dict[str, Path] = {}
    for value in values:
        kind, sep, path = value.partition("=")
        kind = kind.strip()
        if not sep or not kind or not path.strip():
            raise UserError(f"--teacher-for {value!r}: expected KIND=CHECKPOINT, e.g. gap=policies/checkpoints/"
                            "parkour_gap_1.pt")  # fmt: skip
        if kind in out:
            raise UserError(f"--teacher-for {kind}: given twice")
        out[kind] = Path(path.strip())
    return out


def register(app: typer.Typer) -> None:
    app.command("train", epilog="Example: pie-deploy train blind --out runs/blind --steps 2000000")(train_command)
