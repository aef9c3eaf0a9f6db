"""uav-compare's options reach its flights (tools/compare_cli.py)."""

from __future__ import annotations


def test_uav_compare_flies_the_scenario_it_is_given(monkeypatch):
    """uav-compare --scenario reaches the flight (it used to fly the paper scenario whatever it said)."""
    import tools.compare_cli as compare

    seen = []

    class _Flown:
        row = {"ok": True}

    monkeypatch.setattr(compare, "fly_case", lambda case: seen.append(case) or _Flown())
    compare.run_one("r3f2-irl", 1.0, 0, scenario="calm")
    compare.run_one("r3f2-irl", 1.0, 0)
    assert [c.scenario for c in seen] == ["calm", "paper"]
