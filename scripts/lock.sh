#!/usr/bin/env bash
# Refresh constraints.txt: the exact versions scripts/setup.sh and CI install (the ranges stay in pyproject.toml).
# Every pin already in constraints.txt that still satisfies pyproject.toml is kept; to move pins on purpose:
#   scripts/lock.sh --upgrade                      # everything to the newest allowed
#   scripts/lock.sh --upgrade-package mujoco       # one package (repeatable)
# then run the tests (.ci/run) and commit constraints.txt with the change. Needs uv (pip install uv).
set -euo pipefail
cd "$(dirname "$0")/.."
command -v "${UV:-uv}" >/dev/null || { echo "scripts/lock.sh needs uv: pip install uv" >&2; exit 2; }
body=$(mktemp)
trap 'rm -f "$body"' EXIT
grep -v '^#' constraints.txt > "$body" || true  # the pins, without this header: uv keeps them as preferences
"${UV:-uv}" pip compile pyproject.toml --all-extras --universal --python-version 3.11 \
    --annotation-style line --no-header --quiet -o "$body" "$@"
{
    echo "# Pinned versions for pie-deploy on CPython 3.11 (any platform): pip install -c constraints.txt ..."
    echo "# Generated from pyproject.toml (all extras) by scripts/lock.sh; refresh with it, do not edit by hand."
    echo "# torch==X also accepts the CPU build X+cpu."
    cat "$body"
} > constraints.txt
