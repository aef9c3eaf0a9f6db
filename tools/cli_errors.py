"""One clear line for bad files and options, shared by every console script.

A script checks its input files and options before it starts anything, catches
:data:`INPUT_ERRORS` in one place of its ``main`` and returns :func:`fail`'s status: stderr's last
line is ``PROG: error: WHAT`` (what is wrong, where, and what to do) and the exit status is
:data:`BAD_INPUT`, never a traceback. Every loader's error (``VehicleFileError``,
``DisturbanceFileError``, ``ReferenceFileError``, ``SigningKeyError``, ``LogReadError``) is a
``ValueError``; ``LinkError`` and a port in use are ``OSError``.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path

BAD_INPUT = 2  # a bad option or input file (argparse's status for usage errors too)
FAILED = 1  # something went wrong while running

INPUT_ERRORS: tuple[type[BaseException], ...] = (ValueError, OSError)


def describe(exc: BaseException) -> str:
    """``exc`` as one line: an ``OSError`` without its ``[Errno n]`` prefix, with the file it was about."""
    if isinstance(exc, OSError) and exc.strerror:
        text = f"cannot open {exc.filename}: {exc.strerror}" if exc.filename is not None else exc.strerror
    else:
        text = str(exc) or type(exc).__name__
    return " ".join(text.split())


def fail(prog: str, what: BaseException | str, code: int = BAD_INPUT) -> int:
    """Print ``PROG: error: WHAT`` on stderr as one line; return the exit status ``code``."""
    text = what if isinstance(what, str) else describe(what)
    print(f"{prog}: error: {' '.join(text.split())}", file=sys.stderr, flush=True)
    return code


def check_readable(path: str | Path, what: str) -> None:
    """Raise ``OSError`` with a clear message unless ``path`` is a file that can be read."""
    p = Path(path)
    if not p.is_file():
        raise OSError(f"cannot read {what} {p}: {'it is a directory' if p.is_dir() else 'no such file'}")
    if not os.access(p, os.R_OK):
        raise OSError(f"cannot read {what} {p}: permission denied")


def check_writable(path: str | Path, option: str, make_dirs: bool = False) -> None:
    """Raise ``OSError`` now, not after a long run, if the file for ``option`` cannot be written
    (``make_dirs``: its writer creates missing directories)."""
    p = Path(path)
    if p.is_dir():
        raise OSError(f"{option} {p} is a directory; give a file name")
    parent = p.parent
    if not parent.exists() and not make_dirs:
        raise OSError(f"{option} {p}: directory {parent} does not exist; create it or choose another place")
    existing = next(d for d in (parent, *parent.parents) if d.exists())
    if not existing.is_dir() or not os.access(existing, os.W_OK):
        raise OSError(f"{option} {p}: cannot write in {existing}; choose another place")


def _number(test: Callable[[float], bool], what: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number {what}, got {text!r}") from None
        if not math.isfinite(v) or not test(v):
            raise argparse.ArgumentTypeError(f"must be a finite number {what}, got {text!r}")
        return v

    parse.__name__ = f"number {what}"
    return parse


positive = _number(lambda v: v > 0, "> 0")
"""argparse type: a finite float > 0 (durations, speeds, rates)."""

non_negative = _number(lambda v: v >= 0, ">= 0")
"""argparse type: a finite float >= 0 (delays, scales that may be off)."""

fraction = _number(lambda v: 0 < v < 1, "between 0 and 1")
"""argparse type: a finite float strictly between 0 and 1 (normalised thrust)."""


def _port(lowest: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            p = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a port number {lowest}-65535, got {text!r}") from None
        if not lowest <= p <= 65535:
            raise argparse.ArgumentTypeError(f"port must be {lowest}-65535, got {p}")
        return p

    parse.__name__ = "port"
    return parse


local_port = _port(0)
"""argparse type: a UDP port to bind, 0-65535 (0 picks a free one)."""

remote_port = _port(1)
"""argparse type: a UDP port to send to, 1-65535."""


def count(text: str) -> int:
    """argparse type: a whole number >= 1 (repeats, jobs)."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {n}")
    return n
