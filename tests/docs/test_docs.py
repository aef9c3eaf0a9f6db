"""README.md and docs/ hold together: every relative link and anchor resolves, and every option a
page shows for a uav-* program is one that program's --help lists (so a renamed option cannot leave
a guide behind). The oracles are the files on disk and the programs' own --help."""

from __future__ import annotations

import re
import sys
from functools import lru_cache
from pathlib import Path

import pytest

from tools.cli_reference import help_text, programs, render

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
PROGRAMS = sorted(p.name for p in BIN.glob("uav-*"))


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    out, seen = set(), {}
    in_code = False
    for line in page.read_text().splitlines():
        if line.startswith("```"):
            in_code = not in_code
        if in_code or not line.startswith("#"):
            continue
        s = _slug(line.lstrip("#"))
        n = seen.get(s, 0)
        seen[s] = n + 1
        out.add(s if n == 0 else f"{s}-{n}")
    return out


def _links(page: Path) -> list[str]:
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)  # links inside code blocks are not links
    return [t for t in LINK.findall(text) if not re.match(r"[a-z]+:", t)]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_and_anchor_resolves(page):
    bad = []
    for target in _links(page):
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            bad.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            bad.append(f"{target}: no heading with anchor #{anchor} in {dest.relative_to(ROOT)}")
    assert not bad, f"{page.relative_to(ROOT)}: " + "; ".join(bad)


@lru_cache(maxsize=None)
def _help(program: str, sub: str | None = None) -> str:
    """The program's --help as the CLI reference is made of it ("" if it fails)."""
    try:
        return help_text(program, sub)
    except RuntimeError:
        return ""


def _subcommands(program: str) -> set[str]:
    m = re.search(r"\{([a-z0-9,\-]+)\}", _help(program))
    return set(m.group(1).split(",")) if m else set()


def _mentions(page: Path) -> list[tuple[str, str | None, str, str]]:
    """(program, subcommand, option, line) for each --option on a line that names one uav-* program,
    in code (blocks or inline backticks) only: prose may say anything."""
    text = page.read_text()
    chunks = re.findall(r"```(.*?)```", text, flags=re.S) + re.findall(r"`([^`\n]+)`", re.sub(r"```.*?```", "", text, flags=re.S))
    out = []
    for chunk in chunks:
        for line in chunk.splitlines():
            progs = set(re.findall(r"\b(uav-[a-z]+)\b", line)) & set(PROGRAMS)
            if len(progs) != 1:
                continue
            prog = progs.pop()
            after = line.split(prog, 1)[1].split()
            subs = after[0].split("|") if after else []  # a synopsis may name several: "plants|noise|policies"
            sub = after[0] if subs and all(x in _subcommands(prog) for x in subs) else None
            for opt in re.findall(r"(?<![\w-])(--[a-z][a-z0-9\-]*)", line.split(prog, 1)[1]):
                out.append((prog, sub, opt, line.strip()))
    return out


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_option_a_page_shows_is_in_the_programs_help(page):
    bad = []
    for prog, sub, opt, line in _mentions(page):
        helps = "".join(_help(prog, x) for x in sub.split("|")) + _help(prog) if sub else _help(prog)
        if not helps:
            bad.append(f"{prog}{' ' + sub if sub else ''}: --help failed")
        elif not re.search(rf"(?<![\w-]){re.escape(opt)}(?![\w-])", helps):
            bad.append(f"{opt} is not an option of {prog}{' ' + sub if sub else ''} (in: {line[:100]})")
    assert not bad, f"{page.relative_to(ROOT)}: " + "; ".join(sorted(set(bad)))


def test_the_cli_reference_is_the_programs_help_today():
    """docs/cli.md equals what the programs print now (regenerate it with `make docs`)."""
    want = render(lambda p, s: _help(p, s) or help_text(p, s))
    have = (ROOT / "docs" / "cli.md").read_text()
    if have != want:
        diff = [f"{a!r} != {b!r}" for a, b in zip(have.splitlines(), want.splitlines()) if a != b][:3]
        pytest.fail(f"docs/cli.md is not the programs' --help today (run `make docs`); first differences: {diff}")
    assert set(programs()) == set(PROGRAMS) and len(PROGRAMS) >= 15  # every installed uav-* program is on it


def test_the_checks_can_fail(tmp_path):
    page = tmp_path / "p.md"
    page.write_text("# A page\n\n[x](nowhere.md) [y](#a-page) [z](#no-such)\n\n`uav-ctl --no-such-option`\n")
    assert _links(page) == ["nowhere.md", "#a-page", "#no-such"]
    assert _anchors(page) == {"a-page"}
    assert ("uav-ctl", None, "--no-such-option", "uav-ctl --no-such-option") in _mentions(page)
    assert "--no-such-option" not in _help("uav-ctl")
