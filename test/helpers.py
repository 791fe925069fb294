"""Shared test helpers: run the project's own console scripts as users do; read launch files."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def script(name: str) -> str:
    """Path of a console script installed in the test interpreter's environment."""
    path = BIN / name
    if not path.exists():
        raise FileNotFoundError(f'console script {name} not installed in {BIN}')
    return str(path)


def run(args: list[str], timeout: float = 300, **kw: object) -> subprocess.CompletedProcess[str]:
    """Run a command with the test's (DDS-isolated) environment, capturing text output."""
    return subprocess.run(  # type: ignore[call-overload, no-any-return]
        args, capture_output=True, text=True, timeout=timeout, env=dict(os.environ), **kw
    )


def calls(tree: ast.AST, name: str) -> list[ast.Call]:
    """Every call of the plain name ``name`` in a parsed file (e.g. a launch file's Node)."""
    return [
        n
        for n in ast.walk(tree)
        if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id == name
    ]
