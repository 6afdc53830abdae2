"""The checks that catch drift, run by the README's test command (settings in pyproject.toml):
ruff lint and format on the runtime package, mypy on what [tool.mypy] names."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _run(module: str, *args: str) -> None:
    if importlib.util.find_spec(module) is None:
        pytest.skip(f"{module} is not installed (the dev extra installs it)")
    proc = subprocess.run([sys.executable, "-m", module, *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, f"{module} {' '.join(args)}:\n{proc.stdout}\n{proc.stderr}"


def test_ruff_lint_runtime_package() -> None:
    _run("ruff", "check", "companion")


def test_ruff_format_runtime_package() -> None:
    _run("ruff", "format", "--check", "companion")


@pytest.mark.slow
def test_mypy() -> None:
    _run("mypy")
