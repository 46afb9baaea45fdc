"""``pie-deploy report DIR...``: success tables and an HTML report from recorded trial bags."""

from __future__ import annotations

from pathlib import Path

import typer

from pie_deploy.errors import UserError
from pie_deploy.recording.bag import find_bags, load_trial
from pie_deploy.recording.report import format_tables, tables, write_html


def report_command(
    paths: list[Path] = typer.Argument(..., help="Bags, or folders holding bags (searched recursively)."),
    html_out: Path | None = typer.Option(
        Path("report.html"), "--html", help="Where to write the self-contained HTML report."
    ),
    no_html: bool = typer.Option(False, "--no-html", help="Print the tables only."),
    detailed: int = typer.Option(20, "--detailed", help="Trials that get their own plots in the HTML report."),
) -> None:
    """Print success per terrain and level (paper Fig. 4) and the mean terminated level (Table III); write HTML
    with plots: success against level, velocity tracking, base height over the terrain, estimator errors, loop
    timing, depth inputs. Reads other tools' bags too when they carry the standard topics."""
    bags = find_bags(list(paths))
    if not bags:
        raise UserError(f"no bags found under {', '.join(map(str, paths))}")
    trials = [load_trial(b) for b in bags]
    recovered = [str(t.path) for t in trials if t.recovered]
    typer.echo(
        f"{len(trials)} bag(s)" + (f", {len(recovered)} recovered from unclosed recordings" if recovered else "")
    )
    typer.echo(format_tables(tables(trials)))
    if not no_html and html_out is not None:
        try:
            out = write_html(trials, html_out, max_detailed=detailed)
        except OSError as exc:
            raise UserError(f"{html_out}: cannot write the report: {exc.strerror or exc}") from None
        typer.echo(f"report: {out}")


def register(app: typer.Typer) -> None:
    app.command("report")(report_command)
