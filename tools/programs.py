"""How one ``uav-*`` program starts another: the console script beside this interpreter, or, where
the project is not installed as scripts, the same entry point through this interpreter."""

from __future__ import annotations

import sys
from importlib.metadata import entry_points
from pathlib import Path


def program(name: str) -> list[str]:
    """The command line that runs console script ``name`` (e.g. 'uav-sitl'), to extend with options."""
    exe = Path(sys.executable).parent / name
    if exe.exists():
        return [str(exe)]
    found = [ep for ep in entry_points(group="console_scripts") if ep.name == name]
    if not found:
        raise FileNotFoundError(f"{name} is not installed: run make test (or pip install -e .) first")
    module, _, func = found[0].value.partition(":")
    return [sys.executable, "-c", f"import sys; from {module} import {func}; sys.exit({func}())"]
