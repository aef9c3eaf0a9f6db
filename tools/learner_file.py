"""``--learner PRESET|FILE``: the learning settings a program flies with (uav-ctl, uav-fly, uav-learn).

A preset is a name in :data:`PRESETS`; a file is TOML with :class:`controller.learning.learner.LearnerConfig`
keys, a ``[model_free]`` table of :class:`controller.learning.learner.ModelFreeSettings` keys, and optionally
``base = "PRESET"`` to start from a preset instead of the default (:data:`DEFAULT`), e.g.::

    base = "model-free-ekf"
    [model_free]
    max_retries = 12

The settings are logged with the flight (``learner_config``), so ``uav-replay relearn`` uses them.
"""

from __future__ import annotations

import dataclasses

from controller.learning.learner import LearnerConfig, ModelFreeSettings
from sitl_sim.preset_file import preset_or_toml

#: the settings of docs/model-free.md's recipe for an estimator's output (``ekf-typical``): instruments for
#: the position game, windows bridged over a lost sample, exploration doubled while the halves of the data
#: disagree, a 1.5 % halves check and up to 8 retries (a 600-s flight learns both games within 2 %)
MODEL_FREE_EKF = ModelFreeSettings(estimator="iv-position", bridge_lost=True, explore_boost=2.0,
                                   max_uncertainty=0.015, max_retries=8)

PRESETS: dict[str, LearnerConfig] = {
    "paper": LearnerConfig(),  # the nominal-estimate learner of the paper's tables
    "model-free": LearnerConfig(v_estimate="model-free"),
    "model-free-ekf": LearnerConfig(v_estimate="model-free", model_free=MODEL_FREE_EKF),
    # a rigid body flown in Euler angles by the companion (our SITL's --model rigid): the attitude game's
    # known nonlinear signals learned as nuisances (controller/learning/known_terms.py)
    "model-free-rigid": LearnerConfig(v_estimate="model-free", model_free=ModelFreeSettings(attitude_terms="euler-exact")),
}

#: what the programs fly when no --learner is given: the model-free learner (the paper's nominal estimate is
#: ``paper``, the learner of its tables)
DEFAULT = "model-free"

_CHOICES = {"estimator": ("ls", "iv", "iv-position"), "structure": ("axes", "full")}


class LearnerFileError(ValueError):
    """A learner preset or file that cannot be used (the message says what to do)."""


def load_learner(spec: str | None) -> LearnerConfig:
    """The learning settings named by ``spec``: a preset, a TOML file, or None (:data:`DEFAULT`)."""
    if spec is None:
        return PRESETS[DEFAULT]
    data = preset_or_toml(spec, PRESETS, "learner", LearnerFileError)
    if isinstance(data, LearnerConfig):
        return data
    base_name = str(data.pop("base", DEFAULT))
    if base_name not in PRESETS:
        raise LearnerFileError(f"learner file {spec}: base {base_name!r} is not a preset; choose one of {', '.join(PRESETS)}")
    base = PRESETS[base_name]
    mf = data.pop("model_free", {})
    if not isinstance(mf, dict):
        raise LearnerFileError(f"learner file {spec}: model_free must be a table ([model_free])")
    _check_keys(spec, data, LearnerConfig, "", exclude=("model_free",))
    _check_keys(spec, mf, ModelFreeSettings, "model_free.")
    for key, choices in _CHOICES.items():
        if key in mf and mf[key] not in choices:
            raise LearnerFileError(f"learner file {spec}: model_free.{key} must be one of {', '.join(choices)}, "
                                   f"got {mf[key]!r}")
    try:
        cfg = dataclasses.replace(base, **data, model_free=dataclasses.replace(base.model_free, **mf))
        _build(cfg)
    except (TypeError, ValueError) as exc:
        raise LearnerFileError(f"learner file {spec}: {exc}") from None
    return cfg


def _build(cfg: LearnerConfig) -> None:
    """Build the paper's controller with these settings once: what its learners refuse, refused here."""
    from controller.games import NominalModel
    from controller.reference import FigureEight
    from controller.tracking import ControllerConfig, GameTheoreticController
    from sitl_sim.vehicle import load_vehicle

    GameTheoreticController(NominalModel.from_vehicle(load_vehicle()), FigureEight(), ControllerConfig(learner=cfg))


def _check_keys(spec: str, data: dict, cls: type, prefix: str, exclude: tuple[str, ...] = ()) -> None:
    known = {f.name: f for f in dataclasses.fields(cls) if f.name not in exclude}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise LearnerFileError(f"learner file {spec}: unknown key(s) {[prefix + k for k in unknown]}; "
                               f"known keys: {sorted(prefix + k for k in known)}")
    defaults = cls()
    for key, value in data.items():
        default = getattr(defaults, key)
        numeric = isinstance(default, (int, float)) and not isinstance(default, bool)
        if isinstance(default, bool) and not isinstance(value, bool) or \
                numeric and (isinstance(value, bool) or not isinstance(value, (int, float))) or \
                isinstance(default, str) and not isinstance(value, str):
            raise LearnerFileError(f"learner file {spec}: {prefix}{key} must be a {type(default).__name__} "
                                   f"like {default!r}, got {value!r}")
        if isinstance(default, int) and not isinstance(default, bool) and isinstance(value, float):
            raise LearnerFileError(f"learner file {spec}: {prefix}{key} must be a whole number, got {value!r}")


def learner_text(cfg: LearnerConfig, spec: str | None) -> str:
    """What a program says of the learner it flies, e.g. 'learner: model-free (the default; ...)'."""
    kind = ("model-free (no model: the game of the vehicle flown)" if cfg.v_estimate == "model-free"
            else "the paper's nominal estimate (v through the vehicle file)")
    source = f"--learner {spec}" if spec else "the default; --learner paper for the paper's nominal estimate"
    return f"learner: {kind}, {cfg.solver} solver ({source})"


def learner_settings(spec: str | None, v_estimate: str | None = None, solver: str | None = None) -> LearnerConfig:
    """``--learner`` with the programs' own ``--v-estimate`` and ``--solver`` on top (where given)."""
    cfg = load_learner(spec)
    over = {k: v for k, v in (("v_estimate", v_estimate), ("solver", solver)) if v is not None}
    return dataclasses.replace(cfg, **over) if over else cfg
