"""The fault campaign runs, prints its table and says pass/fail honestly (its quick cases; the
whole campaign takes a few minutes and is run by hand: uav-faults)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from tools.faults_cli import CASES, GUARDED_BY, Outcome, table

ROOT = Path(__file__).resolve().parents[2]

BIN = Path(sys.executable).parent


def test_the_quick_cases_pass_and_the_table_has_a_row_each(tmp_path):
    out = tmp_path / "faults.json"
    r = subprocess.run([str(BIN / "uav-faults"), "--only", "bad-input,foreign-ids", "--json", str(out), "--quiet"],
                       capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stdout + r.stderr
    rows = json.loads(out.read_text())
    assert [row["passed"] for row in rows] == [True, True]
    lines = r.stdout.strip().splitlines()
    assert lines[0].startswith("| fault | expected | happened | data lost | result | in `make test` |")
    assert len(lines) == 2 + 2 and all("| PASS |" in line for line in lines[2:])
    assert lines[3].endswith("| `bridge/test_signing_live.py`, `tools/test_fault_campaign.py` |")
    ids = rows[1]
    assert ids["details"]["sitl"]["links"]["offboard"]["disallowed_sender"] > 0
    assert ids["data_lost"].startswith("log 0/")  # every frame the companion handled is in its log


def test_a_failing_case_fails_the_run_and_unknown_cases_are_named():
    assert "| FAIL |" in table([Outcome("x", "y", "z", passed=False)])
    r = subprocess.run([str(BIN / "uav-faults"), "--only", "nosuch"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "unknown case(s) nosuch" in r.stderr and "Traceback" not in r.stderr


def test_every_case_names_the_tests_that_hold_it_in_ci_and_they_exist():
    # CI runs only the quick cases; the table says, per case, which test checks the same behaviour
    assert set(GUARDED_BY) == set(CASES)
    for case, tests in GUARDED_BY.items():
        for t in tests.split(","):
            assert (ROOT / t.strip()).is_file(), (case, t)
