"""Failure injection into the controller (as PX4's ``failure`` command and SYS_FAILURE_EN do for
sensors): exercises the in-flight watch over learned gains. Used by ``uav-ctl --inject-gain-fault``
and the fault campaign; never on by default.
"""

from __future__ import annotations

import numpy as np

GAMES = ("position", "attitude")


def parse_gain_fault(text: str) -> tuple[int, float]:
    """'GAME:SCALE' (e.g. 'attitude:-1') -> (game index, scale), with an error that says what is wanted."""
    game, _, scale = text.partition(":")
    if game not in GAMES:
        raise ValueError(f"--inject-gain-fault wants GAME:SCALE with GAME one of {', '.join(GAMES)}; got {text!r}")
    try:
        k = float(scale)
    except ValueError:
        raise ValueError(f"--inject-gain-fault {text!r}: SCALE must be a number, e.g. attitude:-1") from None
    if not np.isfinite(k):
        raise ValueError(f"--inject-gain-fault {text!r}: SCALE must be finite")
    return GAMES.index(game), k


class LearnedGainFault:
    """Wraps a game-theoretic controller: the moment game ``game``'s learner validates a gain, that
    gain is multiplied by ``scale`` behind validation's back (a solver bug, or a plant the nominal
    model does not describe). Everything else is the wrapped controller's."""

    def __init__(self, ctrl, game: int, scale: float) -> None:  # noqa: ANN001 - a GameTheoreticController
        if not hasattr(ctrl, "learners"):
            raise ValueError("--inject-gain-fault needs a learning controller (r3f2-irl, ls-irl, gd-rl, ...)")
        self.ctrl, self.game, self.scale = ctrl, game, scale
        self.t_injected: float | None = None

    def __getattr__(self, name: str):  # noqa: ANN204 - delegate games, learners, events, bases, ...
        return getattr(self.ctrl, name)

    def tick(self, tel):  # noqa: ANN001, ANN201
        out = self.ctrl.tick(tel)
        lr = self.ctrl.learners[self.game]
        if self.t_injected is None and lr.gain is not None and self.ctrl.K[self.game] is lr.gain:
            lr.gain = lr.gain * self.scale
            self.ctrl.K[self.game] = lr.gain
            self.t_injected = tel.t
            self.ctrl.events.append(f"{GAMES[self.game]}: fault injected, learned gain x {self.scale:g}")
        return out
