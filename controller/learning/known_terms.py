"""Known signals with unknown coefficients: what a rigid body adds to the Euler-angle error dynamics.

``euler-exact`` (what the default learner takes when the data ask for it) is every such term, exactly,
each axis its own; ``euler-rigid``, eight leading products shared by the axes, is what came first.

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

#: name -> how many signals; "euler-rigid": the eight products below; "euler-exact": every term of the rigid
#: body's Euler-angle dynamics, each axis its own (8 roll, 6 pitch, 6 yaw)
TERMS = {"none": 0, "euler-rigid": 8, "euler-exact": 20}
#: the columns each axis' regression takes (roll, pitch, yaw); a set not named here: every axis all of them
AXIS_COLUMNS = {"euler-exact": (tuple(range(0, 8)), tuple(range(8, 14)), tuple(range(14, 20)))}
#: a setting, not a set of signals: "euler-exact" if the data ask for them (the input-lag fit decides), else none
AUTO = "auto"
CANDIDATE = "euler-exact"  # what AUTO may take


def count(name: str) -> int:
    """How many signals ``name`` has; raises with the choices for an unknown name."""
    try:
        return TERMS[name]
    except KeyError:
        raise ValueError(f"known terms must be one of {', '.join(TERMS)}, got {name!r}") from None


def euler_rigid(angles: np.ndarray, rates: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The rigid body's leading terms at G nodes: Euler angles ϑ = (ϕ, θ, ψ) (G, 3) [rad], their rates
    (G, 3) [rad/s], the torque u (..., G, 3) [N m] (e.g. one per candidate lag) -> (..., G, 8): θu_ψ, ϕu_ψ
    (the yaw torque seen by roll and pitch through W⁻¹), ϕψ̇², θψ̇² (centripetal), ϕ̇θ̇, ϕu_θ, ϕϕ̇ψ̇, θθ̇ψ̇
    (the yaw axis'). Chosen by a greedy fit on the figure eight: they leave 0.45 / 0.75 / 0.12 % of the
    roll / pitch / yaw acceleration unexplained (without them 4.4 / 9.8 / 1.7 %; with all 24 second- and
    third-order products 0.40 / 0.69 / 0.08 %)."""
    a = np.asarray(angles, dtype=float)
    r = np.asarray(rates, dtype=float)
    u = np.asarray(u, dtype=float)
    phi, th, dphi, dth, dpsi = a[:, 0], a[:, 1], r[:, 0], r[:, 1], r[:, 2]
    out = np.empty(u.shape[:-1] + (8,))
    out[..., 0], out[..., 1], out[..., 5] = th * u[..., 2], phi * u[..., 2], phi * u[..., 1]
    out[..., 2], out[..., 3], out[..., 4] = phi * dpsi ** 2, th * dpsi ** 2, dphi * dth
    out[..., 6], out[..., 7] = phi * dphi * dpsi, th * dth * dpsi
    return out


def columns(name: str) -> tuple[tuple[int, ...], ...] | None:
    """The signal columns of each axis (roll, pitch, yaw) for ``name``; None: every axis takes all."""
    count(name)
    return AXIS_COLUMNS.get(name)


def euler_exact(angles: np.ndarray, rates: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Every term by which a rigid body flown in ZYX Euler angles departs from the linear game, at G
    nodes: angles ϑ (G, 3) [rad], their rates ϑ̇ (G, 3) [rad/s], the torque u (..., G, 3) [N m] (e.g. one
    per candidate lag) -> (..., G, 20).

    With ϑ̇ = Wω and J ω̇ = u - Dω - ω × Jω (J, D diagonal, unknown), exactly
    ϑ̈_i = Σ_j W_ij (u_j - d_j ω_j - (ω × Jω)_j) / J_j + (Ẇω)_i. Less the linear game's
    (u_i - d_i ϑ̇_i) / J_i, what is left is a sum of measured signals with constant coefficients (functions
    of J and D, the nuisances): roll W₁₂u_y, W₁₃u_z, W₁₂ω_y, W₁₃ω_z, ω_yω_z, W₁₂ω_zω_x, W₁₃ω_xω_y, (Ẇω)_x;
    pitch (W₂₂-1)u_y, W₂₃u_z, W₂₃ω_z, W₂₂ω_zω_x, W₂₃ω_xω_y, (Ẇω)_y; yaw W₃₂u_y, (W₃₃-1)u_z, W₃₂ω_y,
    W₃₂ω_zω_x, W₃₃ω_xω_y, (Ẇω)_z (W₂₁ = W₃₁ = 0, W₁₁ = 1; the rate terms W_ijω_j, j ≠ i, carry
    d_i/J_i - d_j/J_j). The kinematic (Ẇω)_i has coefficient 1; it is given one like the rest, which keeps
    the regression free of any assumption on the angles' convention beyond the signals themselves.
    Measured on a rigid flight of the figure eight: a linear fit leaves 10⁻²-10⁻³ of the acceleration
    unexplained, the eight products of ``euler_rigid`` 10⁻³, these 10⁻⁸."""
    a = np.asarray(angles, dtype=float)
    r = np.asarray(rates, dtype=float)
    u = np.asarray(u, dtype=float)
    sf, cf, tt, ct = np.sin(a[:, 0]), np.cos(a[:, 0]), np.tan(a[:, 1]), np.cos(a[:, 1])
    w12, w13, w22, w23, w32, w33 = sf * tt, cf * tt, cf, -sf, sf / ct, cf / ct
    dphi, dth, dpsi = r[:, 0], r[:, 1], r[:, 2]
    # ω = W⁻¹ϑ̇ (ZYX): p = φ̇ - sθ ψ̇, q = cφ θ̇ + sφ cθ ψ̇, r = -sφ θ̇ + cφ cθ ψ̇
    st = np.sin(a[:, 1])
    p, q, rr = dphi - st * dpsi, cf * dth + sf * ct * dpsi, -sf * dth + cf * ct * dpsi
    # Ẇ = φ̇ ∂W/∂φ + θ̇ ∂W/∂θ, applied to ω
    kin_x = dphi * (cf * tt * q - sf * tt * rr) + dth * (sf * q + cf * rr) / ct ** 2
    kin_y = dphi * (-sf * q - cf * rr)
    kin_z = dphi * (cf * q - sf * rr) / ct + dth * tt * (sf * q + cf * rr) / ct
    gy, gz = rr * p, p * q
    out = np.empty(u.shape[:-1] + (20,))
    uy, uz = u[..., 1], u[..., 2]  # the torque's columns (the rest are the same for every u)
    out[..., 0], out[..., 1], out[..., 8], out[..., 9] = w12 * uy, w13 * uz, (w22 - 1.0) * uy, w23 * uz
    out[..., 14], out[..., 15] = w32 * uy, (w33 - 1.0) * uz
    for j, col in ((2, w12 * q), (3, w13 * rr), (4, q * rr), (5, w12 * gy), (6, w13 * gz), (7, kin_x),
                   (10, w23 * rr), (11, w22 * gy), (12, w23 * gz), (13, kin_y),
                   (16, w32 * q), (17, w32 * gy), (18, w33 * gz), (19, kin_z)):
        out[..., j] = col
    return out


def signals(name: str, angles: np.ndarray, rates: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The signals of ``name`` at G nodes, (..., G, count(name)) for a torque u (..., G, 3)."""
    if name == "euler-rigid":
        return euler_rigid(angles, rates, u)
    if name == "euler-exact":
        return euler_exact(angles, rates, u)
    return np.zeros(np.shape(u)[:-1] + (count(name),))
