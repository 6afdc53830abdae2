#!/usr/bin/env bash
# The whole tree to one standard (issue 23 item 9), run once on the merged tree after
# scripts/rename-packages.py and a reinstall: ruff's safe fixes and ruff format over every folder,
# then the checks tests/test_code_checks.py runs (ruff check, ruff format --check, mypy), which
# read what they cover from pyproject.toml. Until this ran, pyproject excluded the folders that
# had never been formatted (the block between the "lint-tree.sh pending" markers); this removes it.
#
#   scripts/lint-tree.sh            fix, format, then check (mypy included: minutes on 2 cores)
#   scripts/lint-tree.sh --no-mypy  the same without mypy
#
# Only safe fixes: what ruff cannot fix without a possible change of behaviour (zip() without
# strict=, long lines, ...) is listed at the end for a person to fix. Exit status: 0 when every
# check passes.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
mypy=1
[[ "${1:-}" == "--no-mypy" ]] && mypy=0

if grep -q '^# lint-tree.sh pending: begin' pyproject.toml; then
  sed -i '/^# lint-tree.sh pending: begin/,/^# lint-tree.sh pending: end/d' pyproject.toml
  echo "lint-tree: pyproject.toml: ruff now covers the whole tree"
fi

"$PY" -m ruff check --fix --quiet . >/dev/null  # safe fixes only; what is left is reported below
"$PY" -m ruff format --quiet .
"$PY" -m ruff check --fix --quiet . >/dev/null  # formatting can join lines an import sort then orders
echo "lint-tree: ruff's safe fixes and the formatter applied (git diff shows what changed)"

rc=0
echo "lint-tree: ruff check"
"$PY" -m ruff check . || rc=1
echo "lint-tree: ruff format --check"
"$PY" -m ruff format --check . >/dev/null || { "$PY" -m ruff format --check . ; rc=1; }
if (( mypy )); then
  echo "lint-tree: mypy (files from pyproject.toml)"
  "$PY" -m mypy || rc=1
fi
(( rc == 0 )) && echo "lint-tree: every check passes" || echo "lint-tree: the findings above are left to fix by hand"
exit $rc
