"""The paper's figures from a flight (PNG): path vs reference, states vs references, weight
convergence per iteration, and the tracking-error comparison between controllers.

Plot functions take :class:`tools.harness.FlightLog` (and the learners' histories) and write a
file; they never fly anything themselves.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from controller.gare import relative_error, solve_gare  # noqa: E402
from controller.learning.bases import P_to_critic_weights  # noqa: E402


def _save(fig, path: Path) -> Path:  # noqa: ANN001
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_xy(logs: dict, path: Path) -> Path:
    """Figure eight in the horizontal plane: reference and each controller's path."""
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    first = next(iter(logs.values()))
    ax.plot(first.ref_position[:, 0], first.ref_position[:, 1], "k--", lw=1.2, label="reference")
    for name, log in logs.items():
        ax.plot(log.position[:, 0], log.position[:, 1], lw=1.0, label=name)
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("horizontal path (ENU)")
    return _save(fig, path)


def plot_3d(logs: dict, path: Path) -> Path:
    fig = plt.figure(figsize=(7, 5.5))
    ax = fig.add_subplot(projection="3d")
    first = next(iter(logs.values()))
    ax.plot(*first.ref_position.T, "k--", lw=1.0, label="reference")
    for name, log in logs.items():
        ax.plot(*log.position.T, lw=0.9, label=name)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z (up) [m]")
    ax.legend(fontsize=8)
    ax.set_title("3-D path (ENU)")
    return _save(fig, path)


def plot_states(log, name: str, path: Path) -> Path:  # noqa: ANN001
    """Each state against its reference: x, y, z and ϕ, θ, ψ."""
    fig, axes = plt.subplots(3, 2, figsize=(11, 7), sharex=True)
    labels = (("x [m]", "y [m]", "z [m]"), ("roll ϕ [rad]", "pitch θ [rad]", "yaw ψ [rad]"))
    for k in range(3):
        axes[k, 0].plot(log.t, log.ref_position[:, k], "k--", lw=1, label="reference")
        axes[k, 0].plot(log.t, log.position[:, k], lw=1, label=name)
        axes[k, 0].set_ylabel(labels[0][k])
        axes[k, 1].plot(log.t, log.ref_euler[:, k], "k--", lw=1, label="reference")
        axes[k, 1].plot(log.t, log.euler[:, k], lw=1, label=name)
        axes[k, 1].set_ylabel(labels[1][k])
    for ax in axes.flat:
        ax.grid(alpha=0.3)
        _shade_disturbance(ax, log)
    axes[0, 0].legend(fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    fig.suptitle(f"{name}: states and references (shaded: disturbance windows)")
    return _save(fig, path)


def _shade_disturbance(ax, log) -> None:  # noqa: ANN001
    on = np.any(log.truth_disturbance != 0, axis=1)
    if not on.any():
        return
    edges = np.flatnonzero(np.diff(on.astype(int)))
    starts = [log.t[0]] if on[0] else []
    starts += [log.t[i + 1] for i in edges if not on[i]]
    ends = [log.t[i + 1] for i in edges if on[i]] + ([log.t[-1]] if on[-1] else [])
    for a, b in zip(starts, ends):
        ax.axvspan(a, b, color="tab:red", alpha=0.07, lw=0)


def plot_convergence(ctrl, name: str, path: Path, truth: tuple | None = None) -> Path:  # noqa: ANN001
    """Weights per policy iteration for both games: critic weights (with the exact GARE values) and
    the relative errors of P and K; ``truth``: the games of the plant flown (default: the nominal)."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    for col, lr in enumerate(ctrl.learners):
        sol = solve_gare(truth[col] if truth is not None else ctrl.games[col])
        if not lr.history:
            axes[0, col].text(0.5, 0.5, lr.describe(), ha="center", transform=axes[0, col].transAxes)
            continue
        j = [it.j for it in lr.history]
        W = np.array([it.Wc for it in lr.history])
        exact = P_to_critic_weights(ctrl.bases.critic, sol.P)
        ax = axes[0, col]
        for k in range(W.shape[1]):
            line, = ax.plot(j, W[:, k], marker=".", lw=0.9)
            if abs(exact[k]) > 1e-9:
                ax.axhline(exact[k], color=line.get_color(), ls=":", lw=0.8)
        ax.set_title(f"{lr.name} game: critic weights W_c (dotted: GARE)")
        ax.set_xlabel("policy iteration j")
        ax.grid(alpha=0.3)
        ax = axes[1, col]
        ax.semilogy(j, [relative_error(it.P(ctrl.bases), sol.P) for it in lr.history], "o-", label="‖P - P*‖/‖P*‖")
        ax.semilogy(j, [relative_error(it.K, sol.K) for it in lr.history], "s-", label="‖K - K*‖/‖K*‖")
        ax.axhline(0.02, color="k", ls="--", lw=0.8, label="2 %")
        ax.set_xlabel("policy iteration j")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle(f"{name}: weight convergence against the exact GARE solution")
    return _save(fig, path)


def plot_errors(logs: dict, path: Path) -> Path:
    """Position and yaw tracking errors of every controller over time."""
    fig, axes = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
    for name, log in logs.items():
        axes[0].semilogy(log.t, np.maximum(np.linalg.norm(log.xi1[:, :3], axis=1), 1e-5), lw=0.9, label=name)
        axes[1].semilogy(log.t, np.maximum(np.abs(log.xi2[:, 2]), 1e-6), lw=0.9, label=name)
    axes[0].set_ylabel("‖ζ - ζ_r‖ [m]")
    axes[1].set_ylabel("|ψ - ψ_r| [rad]")
    axes[1].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3, which="both")
        _shade_disturbance(ax, next(iter(logs.values())))
    axes[0].legend(fontsize=8, ncol=3)
    fig.suptitle("tracking errors (shaded: disturbance windows)")
    return _save(fig, path)
