"""The mutation pass's catalogue applies to the code as it is, names tests that exist, and its runner
tells a caught mutation from one that survives (the whole pass, `uav-mutate`, is too long for CI: its
last run is in docs/testing.md)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from tools.mutation import MUTATIONS, ROOT, Mutation, MutationError, by_name, run_one


def _test_names(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    return {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)}


@pytest.mark.parametrize("m", MUTATIONS, ids=[m.name for m in MUTATIONS])
def test_every_mutation_applies_once_and_names_tests_that_exist(m: Mutation):
    assert m.mutated() != (ROOT / m.path).read_text()
    assert m.tests
    for node in m.tests:
        file, _, name = node.partition("::")
        assert (ROOT / file).is_file(), node
        assert not name or name in _test_names(ROOT / file), node


def test_names_are_unique_and_unknown_ones_are_named():
    assert len({m.name for m in MUTATIONS}) == len(MUTATIONS)
    with pytest.raises(MutationError, match="unknown mutation.*known: nan-output"):
        by_name(["no-such"])


def test_a_mutation_that_moved_is_an_error_not_a_pass():
    with pytest.raises(MutationError, match="occurs 0 times"):
        Mutation("gone", "-", "controller/frames.py", "text that is not there", "x", ("tests",)).mutated()


def test_the_runner_catches_a_real_mutation_and_lets_a_harmless_one_survive():
    tests = ("tests/controller/test_frames.py",)
    caught = run_one(by_name(["ned-enu"])[0], tests, timeout=120)
    assert caught.verdict == "caught" and caught.failed, caught
    # a comment changes nothing: the same tests pass on that copy (so 'caught' is not the copy's doing)
    harmless = Mutation("comment", "-", "controller/frames.py", "        return np.array([v[1], v[0], -v[2]])",
                        "        return np.array([v[1], v[0], -v[2]])  # the same", tests)
    same = run_one(harmless, tests, timeout=120)
    assert same.verdict == "survived" and not same.failed, same.tail
