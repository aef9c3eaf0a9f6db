"""The two zero-sum games of the paper (SPEC §4-5): error dynamics ξ̇ = F ξ + G (u + v) and costs.

Game 1 (position): ξ₁ = [ζ - ζ_r; ζ̇ - ζ̇_r], F₁ = [[0, I], [0, -K_ζ/m]], G₁ = [[0], [I]].
Game 2 (attitude): ξ₂ = [ϑ - ϑ_r; ϑ̇ - ϑ̇_r], F₂ = [[0, I], [0, -J⁻¹K_ϑ]], G₂ = [[0], [J⁻¹]].
Reward q = ξᵀQξ + uᵀRu - η² vᵀv; the controller u minimises, the lumped disturbance v maximises.
ENU world, Euler angles ZYX, SI units. Pure functions of a :class:`NominalModel`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NominalModel:
    """The parameters the controller believes (from the vehicle file): SI units, FLU body axes."""

    mass: float = 2.33
    gravity: float = 9.8
    inertia: tuple[float, float, float] = (0.16, 0.16, 0.32)
    drag_translational: tuple[float, float, float] = (0.01, 0.01, 0.01)
    drag_rotational: tuple[float, float, float] = (0.015, 0.015, 0.015)

    @classmethod
    def from_vehicle(cls, vehicle) -> "NominalModel":  # noqa: ANN001 - sitl_sim.vehicle.VehicleParams
        """From a :class:`sitl_sim.vehicle.VehicleParams` (the same file the SITL reads)."""
        b = vehicle.body
        return cls(b.mass, b.gravity, tuple(b.inertia), tuple(b.drag_translational), tuple(b.drag_rotational))


@dataclass(frozen=True)
class Costs:
    """Q̂ (6x6), R̂ (3x3) and η² of one game."""

    Q: np.ndarray
    R: np.ndarray
    eta2: float

    @classmethod
    def paper(cls) -> "Costs":
        """SPEC §3: Q̂ = 1.2 I₆, R̂ = 1.4 I₃, η² = 5 (both games)."""
        return cls(1.2 * np.eye(6), 1.4 * np.eye(3), 5.0)


@dataclass(frozen=True)
class Game:
    """ξ̇ = F ξ + G (u + v) with its costs; ``name`` is 'position' or 'attitude'."""

    name: str
    F: np.ndarray
    G: np.ndarray
    costs: Costs

    @property
    def n(self) -> int:
        return self.F.shape[0]

    @property
    def m(self) -> int:
        return self.G.shape[1]

    def reward(self, xi: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """q = ξᵀQξ + uᵀRu - η²vᵀv for rows of xi (k,6), u (k,3), v (k,3)."""
        c = self.costs
        return (
            np.einsum("ki,ij,kj->k", xi, c.Q, xi)
            + np.einsum("ki,ij,kj->k", u, c.R, u)
            - c.eta2 * np.einsum("ki,ki->k", v, v)
        )

    def running_cost(self, xi: np.ndarray, u: np.ndarray) -> np.ndarray:
        """ξᵀQξ + uᵀRu (SPEC §7's J̄ integrand, without the -η²‖v‖² term)."""
        c = self.costs
        return np.einsum("ki,ij,kj->k", xi, c.Q, xi) + np.einsum("ki,ij,kj->k", u, c.R, u)


def position_game(model: NominalModel, costs: Costs | None = None) -> Game:
    """Game 1: the translational error of SPEC eq. (8) with F₁, G₁."""
    Z, I = np.zeros((3, 3)), np.eye(3)
    F = np.block([[Z, I], [Z, -np.diag(model.drag_translational) / model.mass]])
    G = np.vstack([Z, I])
    return Game("position", F, G, costs or Costs.paper())


def attitude_game(model: NominalModel, costs: Costs | None = None) -> Game:
    """Game 2: the rotational error of SPEC eq. (8) with F₂, G₂ (J diagonal)."""
    Z, I = np.zeros((3, 3)), np.eye(3)
    Jinv = np.diag(1.0 / np.asarray(model.inertia, dtype=float))
    F = np.block([[Z, I], [Z, -Jinv @ np.diag(model.drag_rotational)]])
    G = np.vstack([Z, Jinv])
    return Game("attitude", F, G, costs or Costs.paper())
