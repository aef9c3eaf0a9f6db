"""The Table 2 / robustness figures (docs/controllers.md, and the rows README shows of it) are the ones a
run gives today: the table is flown
again (in process, lockstep, deterministic) and every printed figure must equal the run's, rounded as
printed; its claims (Table 2's ordering, compensation on a 30 %-heavier plant, seeds 1-4, the rigid
body) are asserted on the same numbers. A change that moves a figure fails here until README says so."""

from __future__ import annotations

import re
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from controller.factory import make_controller
from controller.games import NominalModel
from controller.gare import relative_error, solve_gare
from sitl_sim.vehicle import load_vehicle
from tools.compare_cli import run_one
from tools.harness import fly

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "docs" / "controllers.md"  # the full table; README shows some of its rows
README = ROOT / "README.md"
COLUMNS = ("J1", "J2", None, None, "rms_pos", "rms_pos_after_10s", "max_pos_after_10s", "rms_yaw")  # as printed


def _table(page: Path = PAGE, marker: str = "`uav-compare --robustness` (J̄ as SPEC §7") -> dict[str, list[str]]:
    """A page's `uav-compare --robustness` table: controller -> its printed cells."""
    text = page.read_text()
    start = text.index(marker)
    rows = {}
    for line in text[start:].splitlines()[2:]:
        if not line.startswith("|"):
            if rows:
                break
            continue
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells[0] not in ("controller", "---"):
            rows[cells[0]] = cells[1:]
    return rows


def _job(label: str) -> tuple[str, float]:
    m = re.fullmatch(r"(\S+?)(?:, mass and J × ([0-9.]+))?", label)
    assert m, f"README row {label!r} is not 'NAME' or 'NAME, mass and J × S'"
    return m.group(1), float(m.group(2) or 1.0)


@pytest.fixture(scope="module")
def flown() -> dict[str, dict]:
    rows = _table()
    jobs = {label: _job(label) for label in rows}
    with ProcessPoolExecutor(max_workers=2) as pool:
        futs = {label: pool.submit(run_one, name, 150.0, 0, s, s) for label, (name, s) in jobs.items()}
        return {label: f.result() for label, f in futs.items()}


def test_every_figure_of_readmes_table_is_todays_run(flown):
    rows = _table()
    assert len(rows) >= 11 and set(rows) == set(flown)
    wrong = []
    for label, cells in rows.items():
        for key, cell in zip(COLUMNS, cells):
            if key is None or not cell:
                continue
            decimals = len(cell.split(".")[1]) if "." in cell else 0
            if f"{flown[label][key]:.{decimals}f}" != cell:
                wrong.append(f"{label} {key}: page {cell}, run {flown[label][key]:.{decimals}f}")
    assert not wrong, "\n".join(wrong)


def test_readmes_headline_rows_are_the_tables():
    headline = _table(README, "Table 2 beside the paper")
    assert len(headline) >= 3 and all(_table()[label] == cells for label, cells in headline.items()), headline


def test_table2_ordering_compensation_and_robustness_claims(flown):
    # Table 2 reproduced in its ordering: R3F2-IRL's J̄₁ below GD-RL's on the same run (the paper's learner)
    assert flown["r3f2-irl/paper"]["J1"] < flown["gd-rl/paper"]["J1"]
    assert flown["r3f2-irl/paper"]["position"]["status"] == "learned"
    assert flown["gd-rl/paper"]["position"]["status"] != "learned"
    # feedforward + compensation: far below the paper controller after the transient; J̄₁ below the paper's 7.68
    ff = flown["r3f2-irl-ff/paper"]
    assert ff["rms_pos_after_10s"] < flown["r3f2-irl/paper"]["rms_pos_after_10s"] / 15 and ff["J1"] < 7.678
    # mass and inertia +-30 %, the controller on the nominal vehicle file: compensated < 0.1 m after
    # 10 s; the uncompensated model-based controller metres off
    for s in ("0.7", "1.3"):
        assert flown[f"r3f2-irl-ff/paper, mass and J × {s}"]["rms_pos_after_10s"] < 0.1
        assert flown[f"gare-hinf, mass and J × {s}"]["rms_pos_after_10s"] > 2.0
    # the model-free learner (the default) learns both games of the plant flown, off-nominal ones too, and
    # R3F2's J̄₁ stays below GD-RL's
    assert flown["r3f2-irl/mf"]["J1"] < flown["gd-rl/mf"]["J1"]
    for label in ("r3f2-irl/mf", "r3f2-irl-ff/mf", "r3f2-irl-ff/mf, mass and J × 0.7", "r3f2-irl-ff/mf, mass and J × 1.3"):
        for game in ("position", "attitude"):
            assert flown[label][game]["status"] == "learned" and flown[label][game]["P_error"] < 0.02, (label, game)


@pytest.mark.parametrize("model,seeds,iterations,bound", [("paper", (1, 2, 3, 4), (4, 7), 7e-4), ("rigid", (0,), (4, 4), 4e-4)],
                         ids=["seeds-1-4", "rigid-body"])
def test_learning_figures_for_other_seeds_and_the_rigid_body(model, seeds, iterations, bound):
    # README: "Seeds 1-4: 4-7 iterations, all within 0.07 %. On the rigid-body plant: 4 iterations, within 0.04 %."
    v = load_vehicle()
    for seed in seeds:
        ctrl = make_controller("r3f2-irl", NominalModel.from_vehicle(v), thrust_max=v.thrust_max,
                               torque_max=tuple(v.torque_max), seed=seed)
        fly(ctrl, duration=150.0, model=model, vehicle=v)
        for lr in ctrl.learners:
            sol = solve_gare(lr.game)  # the nominal plant flown: its own GARE is the learner's target
            it = lr.history[-1]
            assert iterations[0] <= len(lr.history) <= iterations[1], (seed, lr.name, len(lr.history))
            assert relative_error(it.P(ctrl.bases), sol.P) < bound and relative_error(it.K, sol.K) < bound
            assert np.array_equal(ctrl.K[ctrl.learners.index(lr)], it.K)
