"""Shell completion: ``--show-completion`` run from a real bash prints bash's script, which, sourced there, completes
the verbs and a verb's options (the script asks ``pie-deploy`` itself through ``_PIE_DEPLOY_COMPLETE``)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pie_deploy.cli import COMMAND_MODULES

PIE = Path(sys.executable).parent / "pie-deploy"
VERBS = {name.replace("_", "-") for name in COMMAND_MODULES}

pytestmark = pytest.mark.skipif(shutil.which("bash") is None or not PIE.exists(), reason="needs bash and the script")


def _script() -> str:
    """The script as a bash user gets it: the shell is found from the parent processes (an argument naming it is
    ignored), so bash runs the command (a compound command: bash would exec a lone one, leaving no bash parent)."""
    command = f'"{PIE}" --show-completion; exit $?'
    done = subprocess.run(["bash", "--norc", "-c", command], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return done.stdout


def _complete(words: list[str]) -> set[str]:
    """What bash offers after ``words`` (the last one being completed), with the script sourced."""
    line = " ".join(f'"{w}"' for w in words)
    program = f"""{_script()}
COMP_WORDS=({line}); COMP_CWORD={len(words) - 1}
_pie_deploy_completion {PIE}
printf '%s\\n' "${{COMPREPLY[@]}}"
"""
    done = subprocess.run(["bash", "--norc", "-c", program], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return set(done.stdout.split())


def test_show_completion_prints_a_bash_script() -> None:
    script = _script()
    assert "complete -o default -F _pie_deploy_completion pie-deploy" in script
    assert "_PIE_DEPLOY_COMPLETE=complete_bash" in script


def test_the_script_completes_every_verb() -> None:
    assert _complete(["pie-deploy", ""]) >= VERBS


def test_the_script_completes_a_verbs_options() -> None:
    offered = _complete(["pie-deploy", "sim-check", "--rob"])
    assert "--robots" in offered and all(option.startswith("--rob") for option in offered), offered
