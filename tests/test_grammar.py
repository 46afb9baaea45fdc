"""The CLI grammar: every old spelling still works with the new meaning, help shows choices and flags as such,
``-h`` works everywhere, every verb's help ends with an example, logging options, one-line usage errors."""

from __future__ import annotations

import json
import logging
import re
import subprocess
import sys
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from pie_deploy.cli import app
from pie_deploy.config.resources import default_sim_policy
from pie_deploy.errors import UserError
from pie_deploy.grammar import rewrite_aliases, setup_logging
from tests.support.paths import BLIND_POLICY, REPO

CLI = typer.main.get_command(app)


def _verb(path: tuple[str, ...]):
    command = CLI
    for name in path:
        command = command.commands[name]
    return command


def _params(path: tuple[str, ...], args: list[str]) -> dict:
    """What click hands the verb's function for ``args`` (parsing only; nothing runs)."""
    return _verb(path).make_context(" ".join(path), list(args)).params


def _leaf_verbs(command=CLI, path: tuple[str, ...] = ()):
    for name, sub in command.commands.items():
        if hasattr(sub, "commands"):
            yield from _leaf_verbs(sub, (*path, name))
        else:
            yield (*path, name)


LEAVES = sorted(_leaf_verbs())

#: (verb, the old spelling, the new spelling): each pair must parse to the same values.
ALIASES = [
    (("record", "trial"), ["--scenario", "gap", "--out", "b"], ["--terrain", "gap", "--out", "b"]),
    (("record", "trial"), ["--scenario=gap", "--out", "b"], ["--terrain", "gap", "--out", "b"]),
    (("record", "trial"), ["--terrain", "flat", "--time-limit", "3", "--out", "b"],
     ["--terrain", "flat", "--duration", "3", "--out", "b"]),
    (("record", "trial"), ["--terrain", "flat", "--vx", "0.5", "--out", "b"],
     ["--terrain", "flat", "--cmd", "0.5,0,0", "--out", "b"]),
    (("record", "trial"), ["--terrain", "flat", "--vx=-0.2", "--out", "b"],
     ["--terrain", "flat", "--cmd", "-0.2,0,0", "--out", "b"]),
    (("export",), ["-o", "x.onnx"], ["--out", "x.onnx"]),
    (("export",), ["--output", "x.onnx"], ["--out", "x.onnx"]),
    (("export",), ["--output=x.onnx"], ["--out", "x.onnx"]),
    (("report",), ["bags", "--html", "r.html"], ["bags", "--report", "r.html"]),
    (("fake-robot",), ["--duration-s", "3"], ["--duration", "3"]),
    (("sysid",), ["runs", "-o", "d.yaml"], ["runs", "--out", "d.yaml"]),
]  # fmt: skip


@pytest.mark.parametrize(("verb", "old", "new"), ALIASES, ids=[" ".join(o) for _, o, _ in ALIASES])
def test_an_old_spelling_parses_to_the_new_meaning(verb, old, new):
    assert _params(verb, old) == _params(verb, new)


def test_aliases_stop_at_double_dash_and_leave_other_arguments_alone():
    aliases = {"--old": "--new", "--vx": lambda v: ["--cmd", f"{v},0,0"]}
    args = ["x", "--vx", "1", "--old=2", "--other", "--old", "--", "--old"]
    assert rewrite_aliases(args, aliases, {"--vx"}) == ["x", "--cmd", "1,0,0", "--new=2", "--other", "--new", "--",
                                                        "--old"]  # fmt: skip
    with pytest.raises(typer.BadParameter, match="--vx"):
        rewrite_aliases(["--vx"], aliases, {"--vx"})


def test_record_trial_with_the_old_spellings_records_the_new_meaning(tmp_path, monkeypatch):
    """End to end: ``--scenario flat --vx 0.3 --time-limit 1`` runs the trial ``--terrain flat --cmd 0.3,0,0
    --duration 1`` describes, and the bag says so."""
    from pie_deploy.recording.bag import load_trial

    result = CliRunner().invoke(app, ["record", "trial", "--policy", str(BLIND_POLICY), "--scenario", "flat",
                                      "--vx", "0.3", "--time-limit", "1", "--out", str(tmp_path)])  # fmt: skip
    assert result.exit_code == 0, result.output
    from pie_deploy.simcheck.trial.spec import spec_from_id

    info = load_trial(tmp_path / "flat-s0").info
    assert info["terrain"] == "flat"
    (phase,) = spec_from_id(info["extra"]["trial_id"]).phases  # the trial id holds what ran
    assert tuple(phase.command) == (0.3, 0.0, 0.0) and phase.duration_s == 1.0


def test_positional_policy_is_the_hidden_alias_of_policy_for_inspect_and_sim_check():
    old = CliRunner().invoke(app, ["inspect", str(BLIND_POLICY), "--runs", "3", "--json"])
    new = CliRunner().invoke(app, ["inspect", "--policy", str(BLIND_POLICY), "--runs", "3", "--json"])
    assert old.exit_code == new.exit_code == 0, old.output + new.output
    assert json.loads(old.stdout)["card"] == json.loads(new.stdout)["card"]
    both = CliRunner().invoke(app, ["inspect", str(BLIND_POLICY), "--policy", str(BLIND_POLICY)])
    assert isinstance(both.exception, UserError) and "give it once" in str(both.exception)
    assert _params(("sim-check",), [str(BLIND_POLICY)])["policy_arg"] == str(BLIND_POLICY)
    missing = CliRunner().invoke(app, ["sim-check", "nope.onnx", "--skip-trials"])
    assert isinstance(missing.exception, UserError) and "nope.onnx: policy file not found" in str(missing.exception)


def test_policy_defaults_to_the_reference_in_simulation_only():
    assert default_sim_policy().is_file()
    assert default_sim_policy().resolve() == (REPO / "policies" / "pie_sim.onnx").resolve()
    expected = "--robot lite3 needs an explicit --policy PATH (no default policy on the real robot)"
    trial = ["record", "trial", "--robot", "lite3", "--terrain", "flat", "--out", "b"]
    for args in (["run", "--robot", "lite3"], trial):
        result = CliRunner().invoke(app, args)
        assert isinstance(result.exception, UserError), result.output
        assert str(result.exception) == expected


@pytest.mark.parametrize("verb", LEAVES, ids=" ".join)
def test_every_verb_has_h_and_its_help_ends_with_an_example(verb):
    result = CliRunner().invoke(app, [*verb, "-h"], terminal_width=120)
    assert result.exit_code == 0, result.output
    assert "Example:" in result.output
    tail = " ".join(result.output.split("Example:")[-1].split())  # the example, however the terminal wrapped it
    assert tail.startswith(f"pie-deploy {' '.join(verb)} ") and "│" not in tail, tail
    assert "<bool>" not in result.output  # flags render as flags
    if re.search(r"--robot\s", result.output):
        assert "<sim|lite3>" in result.output  # a choice, not <str>


def test_help_lists_choices_and_hides_the_old_spellings():
    def help_of(*verb):
        return CliRunner().invoke(app, [*verb, "--help"], terminal_width=160).output

    run = help_of("run")
    assert "<sim|lite3>" in run and "<lying|standing>" in run
    trial = help_of("record", "trial")
    assert "<mcap|sqlite3>" in trial and "--terrain" in trial
    assert not any(old in trial for old in ("--scenario", "--vx", "--time-limit"))
    assert "--output" not in help_of("export") and "<pie|mlp|mlp_history>" in help_of("export")
    assert "--html" not in help_of("report") and "--duration-s" not in help_of("fake-robot")
    for verb in (("report",), ("inspect",), ("parity",), ("sim-check",), ("run",), *(("calibrate", c) for c in
                 ("camera", "imu", "joints"))):  # fmt: skip
        assert "--json" in help_of(*verb), verb
    for group in ((), ("record",), ("calibrate",)):
        assert CliRunner().invoke(app, [*group, "-h"]).exit_code == 0


def _console(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pie_deploy", *args], capture_output=True, text=True, timeout=120,
                          cwd=cwd)  # fmt: skip


def test_usage_errors_are_one_line_and_exit_2():
    for args, message in (
        (["run", "--robot", "moon"], "error: Invalid value for '--robot': 'moon' is not one of 'sim', 'lite3'."),
        (["run", "--bogus"], "error: No such option: --bogus"),
        (["record", "trial", "--out", "b"], "error: Missing option '--terrain'."),
        (["run", "--level", "3"], "error: --level needs --terrain KIND"),
    ):
        proc = _console(*args)
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.count("\n") == 1 and proc.stderr.startswith(message), proc.stderr


def test_verbose_and_log_file(tmp_path):
    log_file = tmp_path / "run.log"
    proc = _console("-vv", "--log-file", str(log_file), "run", "--policy", str(BLIND_POLICY), "--spawn", "standing",
                    "--duration", "0.2", "--quiet", "--json")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)  # --json: stdout is the JSON object alone
    assert doc["exit_status"] == 0 and doc["end_reason"] == "run ended" and doc["timing"]["periods"] == doc["periods"]
    assert "WAIT_STATE -> POLICY" in proc.stderr  # -vv: the controller's log records through rich's handler
    assert "INFO pie_deploy.control.controller: WAIT_STATE -> POLICY" in log_file.read_text()


def test_logging_setup_levels_and_an_unwritable_log_file(tmp_path):
    root = logging.getLogger()
    before = list(root.handlers)
    try:
        setup_logging(0, None)
        assert root.level == logging.WARNING
        setup_logging(1, None)
        ours = [h for h in root.handlers if getattr(h, "_pie_deploy", False)]
        assert root.level == logging.INFO and len(ours) == 1  # replaced, not stacked
        with pytest.raises(UserError, match="--log-file"):
            setup_logging(0, tmp_path / "no" / "such" / "dir.log")
    finally:
        for handler in list(root.handlers):
            if handler not in before:
                root.removeHandler(handler)


def _examples(text: str) -> list[list[str]]:
    """``pie-deploy ...`` command lines of a markdown file, without comments, prompts and optional brackets."""
    import re
    import shlex

    found = []
    # A command broken over lines with a trailing backslash is one command, as the shell reads it.
    for line in re.sub(r"\\\n\s*", " ", text).splitlines():
        line = line.strip().removeprefix("$ ").removeprefix(".venv/bin/")
        m = re.search(r"(?:^|&& )(?:\.venv/bin/)?pie-deploy (.*)$", line)
        if m is None or "`" in line or "..." in line or "|" in m[1]:
            continue  # prose, or a synopsis with alternatives
        words = shlex.split(m[1].split("  #")[0].split("(exit")[0].replace("[", "").replace("]", ""))
        found.append(words)
    return found


#: The READMEs and every page of the docs site (the tutorials' folder too).
EXAMPLE_FILES = ["README.md", "policies/README.md",
                 *(p.relative_to(REPO).as_posix() for p in sorted((REPO / "docs").rglob("*.md")))]  # fmt: skip


def test_every_readme_example_parses_with_the_current_grammar():
    """Every example in the READMEs and docs/ uses options that exist with valid values (what they do is tested by
    each verb's own tests; ``-h`` examples above)."""
    examples = [words for f in EXAMPLE_FILES for words in _examples((REPO / f).read_text())]
    assert len(examples) > 20
    for words in examples:
        command, rest = CLI, list(words)
        path = []
        while hasattr(command, "commands") and rest and not rest[0].startswith("-"):
            path.append(rest[0])
            command = command.commands[rest.pop(0)]
        if hasattr(command, "commands"):  # a group's own option (--show-completion): its callback would exit
            options = {o for p in command.params for o in p.opts}
            assert rest and rest[0] in options, f"pie-deploy {' '.join(words)}: no such option"
            continue
        old = set(getattr(command, "hidden_aliases", {}))
        assert not old & {w.split("=")[0] for w in rest}, f"pie-deploy {' '.join(words)}: an old spelling"
        try:
            params = command.make_context(" ".join(path), rest).params
        except Exception as exc:
            raise AssertionError(f"pie-deploy {' '.join(words)}: {exc}") from exc
        assert params.get("policy_arg") is None, f"pie-deploy {' '.join(words)}: positional POLICY, not --policy"


def test_the_tutorials_commands_are_among_those_parsed():
    """The tutorials (docs/tutorials/) are in the examples parsed above, each with its commands."""
    tutorials = sorted((REPO / "docs" / "tutorials").glob("*.md"))
    assert len(tutorials) == 3
    for page in tutorials:
        assert page.relative_to(REPO).as_posix() in EXAMPLE_FILES
        assert len(_examples(page.read_text())) >= 5, page.name
