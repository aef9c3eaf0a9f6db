"""Known signals with unknown coefficients: what a rigid body adds to the Euler-angle error dynamics.

The paper's attitude game is linear in Euler angles, J ϑ̈ = -K_ϑ ϑ̇ + u₂. A rigid body is not: with
ω = W(ϑ) ϑ̇ and J ω̇ = τ - K ω - ω × Jω, its ϑ̈ also carries products of roll and pitch with the
torque (W⁻¹), of the rates with each other (Ẇ ϑ̇ and the gyroscopic ω × Jω) and of roll and pitch
with those (measured: a linear fit leaves 4 / 10 / 1.7 % of the roll / pitch / yaw acceleration
unexplained on the figure eight, 0.1-0.8 % with eight of these products). Their coefficients depend on
J and would be a model; the products themselves are measured signals. So the model-free regression
gives each an unknown coefficient (a nuisance, like the constant input), and the game it learns is the
linear part: the linearisation's GARE. Pure functions.
"""

from __future__ import annotations

import numpy as np

#: name -> how many signals; "euler-rigid": the eight below
TERMS = {"none": 0, "euler-rigid": 8}
#: a setting, not a set of signals: "euler-rigid" if the data ask for them (the input-lag fit decides), else none
AUTO = "auto"
CANDIDATE = "euler-rigid"  # what AUTO may take


def count(name: str) -> int:
    """How many signals ``name`` has; raises with the choices for an unknown name."""
    try:
        return TERMS[name]
    except KeyError:
        raise ValueError(f"known terms must be one of {', '.join(TERMS)}, got {name!r}") from None


def euler_rigid(angles: np.ndarray, rates: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The rigid body's leading terms at G nodes: Euler angles ϑ = (ϕ, θ, ψ) (G, 3) [rad], their rates
    (G, 3) [rad/s], the torque u (G, 3) [N m] -> (G, 8): θu_ψ, ϕu_ψ (the yaw torque seen by roll and pitch
    through W⁻¹), ϕψ̇², θψ̇² (centripetal), ϕ̇θ̇, ϕu_θ, ϕϕ̇ψ̇, θθ̇ψ̇ (the yaw axis'). Chosen by a greedy fit on
    the figure eight: they leave 0.45 / 0.75 / 0.12 % of the roll / pitch / yaw acceleration unexplained
    (without them 4.4 / 9.8 / 1.7 %; with all 24 second- and third-order products 0.40 / 0.69 / 0.08 %)."""
    a = np.asarray(angles, dtype=float)
    r = np.asarray(rates, dtype=float)
    u = np.asarray(u, dtype=float)
    phi, th, dphi, dth, dpsi = a[:, 0], a[:, 1], r[:, 0], r[:, 1], r[:, 2]
    return np.stack([th * u[:, 2], phi * u[:, 2], phi * dpsi ** 2, th * dpsi ** 2, dphi * dth, phi * u[:, 1],
                     phi * dphi * dpsi, th * dth * dpsi], axis=1)


def signals(name: str, angles: np.ndarray, rates: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The signals of ``name`` at G nodes, (G, count(name))."""
    if name == "euler-rigid":
        return euler_rigid(angles, rates, u)
    return np.zeros((len(angles), count(name)))
