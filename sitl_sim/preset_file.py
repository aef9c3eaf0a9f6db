"""``--OPTION PRESET|FILE``: the rule every preset-or-file option follows (``--sensors``, ``--learner``).

A spec is a preset's name, or the path of a TOML file (a name without a suffix that is no file is
taken for a misspelt preset and refused with the list of presets).
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import TypeVar

T = TypeVar("T")


def preset_or_toml(spec: str, presets: Mapping[str, T], kind: str, error: type[ValueError]) -> T | dict:
    """The preset called ``spec``, or the table its TOML file holds; ``kind`` names the file in messages
    ("sensor", "learner"), ``error`` is raised with what is wrong and what to do."""
    if spec in presets:
        return presets[spec]
    path = Path(spec)
    if not path.suffix and not path.exists():
        raise error(f"unknown {kind} preset {spec!r}; choose one of {', '.join(presets)} or give a TOML file")
    try:
        return tomllib.loads(path.read_text())
    except OSError as exc:
        raise error(f"cannot read {kind} file {spec}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{kind} file {spec} is not valid TOML: {exc}") from None
