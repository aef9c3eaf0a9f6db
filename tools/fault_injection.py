"""Failure injection into the controller (as PX4's ``failure`` command and SYS_FAILURE_EN do for
sensors): exercises the in-flight watch over learned gains. Used by ``uav-ctl --inject-gain-fault``
and the fault campaign; never on by default.
"""

from __future__ import annotations

import numpy as np

GAMES = ("position", "attitude")
AXES = (("x", "y", "z"), ("roll", "pitch", "yaw"))  # the rows of each game's gain: its inputs (ENU, FLU)


def parse_gain_fault(text: str) -> tuple[int, float, int | None]:
    """'GAME[.AXIS]:SCALE' (e.g. 'attitude:-1', 'position.x:-1') -> (game, scale, input row or None
    for the whole gain), with an error that says what is wanted."""
    want = ("--inject-gain-fault wants GAME[.AXIS]:SCALE with GAME one of position, attitude and AXIS one of "
            "x, y, z (position) or roll, pitch, yaw (attitude)")
    name, _, scale = text.partition(":")
    game, dot, axis = name.partition(".")
    if game not in GAMES:
        raise ValueError(f"{want}; got {text!r}")
    i = GAMES.index(game)
    if dot and axis not in AXES[i]:
        raise ValueError(f"{want}; got axis {axis!r} in {text!r}")
    try:
        k = float(scale)
    except ValueError:
        raise ValueError(f"--inject-gain-fault {text!r}: SCALE must be a number, e.g. attitude:-1") from None
    if not np.isfinite(k):
        raise ValueError(f"--inject-gain-fault {text!r}: SCALE must be finite")
    return i, k, AXES[i].index(axis) if axis else None


class LearnedGainFault:
    """Wraps a game-theoretic controller: the moment game ``game``'s learner validates a gain, that
    gain (or only its row ``row``: one input axis) is multiplied by ``scale`` behind validation's back
    (a solver bug, or a plant the nominal model does not describe). Everything else is the wrapped
    controller's."""

    def __init__(self, ctrl, game: int, scale: float, row: int | None = None) -> None:  # noqa: ANN001
        if not hasattr(ctrl, "learners"):
            raise ValueError("--inject-gain-fault needs a learning controller (r3f2-irl, ls-irl, gd-rl, ...)")
        self.ctrl, self.game, self.scale, self.row = ctrl, game, scale, row
        self.t_injected: float | None = None

    def __getattr__(self, name: str):  # noqa: ANN204 - delegate games, learners, events, bases, ...
        return getattr(self.ctrl, name)

    def tick(self, tel):  # noqa: ANN001, ANN201
        self.command(tel)
        return self.learn()

    def command(self, tel):  # noqa: ANN001, ANN201 - the wrapped controller's (the fault comes with learn)
        return self.ctrl.command(tel)

    def learn(self):  # noqa: ANN201
        out = self.ctrl.learn()
        lr = self.ctrl.learners[self.game]
        if self.t_injected is None and lr.gain is not None and self.ctrl.K[self.game] is lr.gain:
            k = np.array(lr.gain, dtype=float)
            k[slice(None) if self.row is None else self.row] *= self.scale
            lr.gain = k
            self.ctrl.K[self.game] = lr.gain
            self.t_injected = out.t
            where = "" if self.row is None else f" ({AXES[self.game][self.row]} row)"
            self.ctrl.events.append(f"{GAMES[self.game]}: fault injected, learned gain{where} x {self.scale:g}")
        return out
