"""``--learner PRESET|FILE`` (tools/learner_file.py): the settings a flight learns with, by name or file.

The oracle for a file is the dataclass it names, built by hand from the same keys; the bad inputs'
messages are checked in tests/tools/test_cli_errors.py, here that they are refused at all.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest

from controller.learning.learner import LearnerConfig, ModelFreeSettings
from tools.learner_file import PRESETS, LearnerFileError, learner_settings, load_learner

BIN = Path(sys.executable).parent


def test_a_file_starts_from_its_base_preset_and_overrides_only_what_it_names(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text('base = "model-free-ekf"\nmax_iterations = 12\n[model_free]\nmax_retries = 12\n')
    ekf = PRESETS["model-free-ekf"]
    want = dataclasses.replace(ekf, max_iterations=12, model_free=dataclasses.replace(ekf.model_free, max_retries=12))
    assert load_learner(str(f)) == want
    assert want.model_free.estimator == "iv-position" and want.v_estimate == "model-free"  # the base's kept
    plain = tmp_path / "plain.toml"
    plain.write_text('v_estimate = "model-free"\n[model_free]\nbridge_lost = true\n')
    assert load_learner(str(plain)) == LearnerConfig(v_estimate="model-free", model_free=ModelFreeSettings(bridge_lost=True))


def test_no_learner_is_the_model_free_one_and_the_programs_own_options_win(tmp_path):
    assert load_learner(None) == LearnerConfig(v_estimate="model-free") == PRESETS["model-free"]
    assert PRESETS["paper"] == LearnerConfig() and LearnerConfig().v_estimate == "nominal"  # the paper's, by name
    f = tmp_path / "no_base.toml"
    f.write_text('max_iterations = 12\n')  # a file without a base starts from the default
    assert load_learner(str(f)) == LearnerConfig(v_estimate="model-free", max_iterations=12)
    cfg = learner_settings("model-free-ekf", v_estimate="nominal", solver="ls")
    assert (cfg.v_estimate, cfg.solver) == ("nominal", "ls")
    assert cfg.model_free == PRESETS["model-free-ekf"].model_free


@pytest.mark.parametrize("text", [
    '[model_free]\nmax_retry = 8\n',            # misspelt
    'window = 10\n',                             # not a LearnerConfig key
    '[model_free]\nestimator = "instrumental"\n',
    '[model_free]\nstructure = "diagonal"\n',
    '[model_free]\nbridge_lost = "yes"\n',
    '[model_free]\nmax_retries = 2.5\n',
    '[model_free]\nmax_uncertainty = "1 %"\n',
    'v_estimate = "magic"\n',
    'base = "fast"\n',
    'model_free = 3\n',
    'v_estimate = "model-free"\n[model_free]\ncalm_min_blocks = 1\n',  # the controller refuses it (the gate needs 3)
    '[model_free\n',                             # not TOML
])
def test_a_bad_learner_file_is_refused(tmp_path, text):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(LearnerFileError, match="bad.toml"):
        load_learner(str(f))


def test_uav_learn_flies_with_the_settings_of_the_file(tmp_path):
    """The learners of the flight are built with the file's settings (what they wait for says so), and
    the report names the settings it flew."""
    f = tmp_path / "mine.toml"
    f.write_text('base = "model-free"\n[model_free]\nmin_windows = 77\n')
    out = {}
    for name, learner in (("file", str(f)), ("preset", "model-free")):
        js = tmp_path / f"{name}.json"
        r = subprocess.run([str(BIN / "uav-learn"), "--learner", learner, "--duration", "1", "--scenario", "calm",
                            "--json", str(js), "--quiet"], capture_output=True, text=True, timeout=300)
        assert r.returncode == 1, r.stderr[-2000:]  # 1: not learned (in 1 s)
        out[name] = json.loads(js.read_text())
    assert out["file"]["settings"]["learner"] == str(f) and out["file"]["settings"]["v_estimate"] == "model-free"
    for game in ("position", "attitude"):
        assert out["file"][game]["status_text"].endswith("(0/77 windows)")
        assert out["preset"][game]["status_text"].endswith("(0/200 windows)")

