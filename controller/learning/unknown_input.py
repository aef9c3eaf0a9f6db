"""An unknown input that comes, varies and goes: learning *through* a disturbance, not waiting it out.

The model-free Bellman identity (controller/learning/model_free.py) carries a term 2ξᵀb for an unknown input
c entering the rates (b = P_l c: a hover-thrust error, a steady wind). One b for the whole flight
holds while c is constant; the paper's disturbance a(t) switches on and off and varies inside its
windows. The flight's windows are cut into blocks of ``block_s`` seconds and each block is judged
from the data alone, per game axis:

- **shared**: the block is explained by the flight's one b. Its rows stay as they are, so the slow
  content of the data (the exploration's low tones, which pin the critic's slow modes) is kept;
- **own input**: it is not, but it is once it has an input of its own, c₀ + c₁(t − t_block) (a
  disturbance that acts over it and varies slowly). Those nuisance unknowns are eliminated exactly by
  projecting the block's rows onto the orthogonal complement of their b and trend columns (the
  "within" transformation of fixed-effects regression), so the block still contributes what its own
  input cannot mimic;
- **left out**: not even then (the input jumps inside it, a disturbance switching on or off). Its
  rows become zero rows, which the solvers skip as no information.

"Explained" is judged against a robust fit: trimmed least squares over blocks, every block weighing
the same (a block with a jump can have residuals 10⁵ times the others' and would carry a plain fit),
and a block is unexplained when its relative residual lies beyond ``z`` robust standard deviations
(1.4826 MAD, on a log scale) of the kept blocks' and is at least :data:`RATIO` times their median. No model of the disturbance, of F or of G is used.
Pure functions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: a block whose rows' relative residual is below this is explained, whatever the other blocks fit to
FLOOR = 1e-3
#: nor is a block unexplained unless its relative residual is this many times the kept blocks' median:
#: a model's own error (a rigid body's nonlinearity, an estimator's noise) spreads the blocks' residuals
#: over a decade, a disturbance switching on lifts a block's by three to five
RATIO = 20.0
#: and a block with an input of its own is kept only if that brings its residual within this many times the
#: kept blocks' median (an input that only half explains the block is the sign of something else: a rigid
#: body's nonlinearity at the larger angles a disturbance makes)
OWN_RATIO = 3.0
SHARED, OWN, LEFT_OUT = 0, 1, 2  # what a row's block is (see the module docstring)


@dataclass(frozen=True)
class InputGroups:
    """Which rows and b columns go together: ``rows[g]`` (indices into the row stack, one per window in
    window order) and ``cols[g]`` (the columns of that group's b), for each group g (an axis's game, or
    the whole game in the full layout)."""

    rows: tuple[np.ndarray, ...]
    cols: tuple[np.ndarray, ...]


def groups_of(layout, n_windows: int) -> InputGroups:  # noqa: ANN001 - model_free.Layout | AxesLayout
    """The groups of a layout: per axis for :class:`~controller.learning.model_free.AxesLayout` (rows w·m + a, b at
    columns offset(a) + 7, + 8), one for :class:`~controller.learning.model_free.Layout` (b: the last n columns)."""
    w = np.arange(n_windows)
    if hasattr(layout, "offset"):
        m = layout.m
        return InputGroups(tuple(w * m + a for a in range(m)),
                           tuple(layout.offset(a) + np.array([7, 8]) for a in range(m)))
    return InputGroups((w,), (np.arange(layout.size - layout.n, layout.size),))


def block_index(t0: np.ndarray, t1: np.ndarray, block_s: float) -> np.ndarray:
    """Each window's block: the block [k·B, (k+1)·B) its midpoint falls in (t0, t1 [s], B [s])."""
    if not block_s > 0:
        raise ValueError(f"an unknown input's block must be > 0 s, got {block_s}")
    return np.floor(0.5 * (np.asarray(t0) + np.asarray(t1)) / block_s).astype(np.int64)


def trend_regressors(mom, blocks: np.ndarray, block_s: float, layout) -> np.ndarray:  # noqa: ANN001
    """The columns of a trend c₁(t - t_c) of the unknown input in each block (t_c: the block's middle):
    -2∫kξ(t - t_c)dτ = -2(∫kξτ + (t₀ - t_c)∫kξ), for each row in the layout's row order: (N·m, 2) per
    axis (:class:`~controller.learning.model_free.AxesLayout`), (N, n) for the full layout."""
    tc = (blocks + 0.5) * block_s
    S = -2.0 * (mom.Sxt + (mom.t0 - tc)[:, None] * mom.Sx)  # (N, n)
    if hasattr(layout, "offset"):
        m = layout.m
        return np.stack([S[:, [a, m + a]] for a in range(m)], axis=1).reshape(len(S) * m, 2)
    return S


def _members(blocks: np.ndarray) -> list[np.ndarray]:
    """Window indices of each block, in block order."""
    order = np.argsort(blocks, kind="stable")
    return np.split(order, np.flatnonzero(np.diff(blocks[order])) + 1)


def within_blocks(Xi: np.ndarray, C: np.ndarray, blocks: np.ndarray, groups: InputGroups,
                  extra: np.ndarray | None = None, only: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Ξ and C with each block's own unknown input eliminated: for every group and block, the rows are
    projected onto the orthogonal complement of their b columns (which become zero) and of ``extra``
    (len(C), k), further nuisance columns of each row (a trend). ``only`` (bool, len(C)): the rows whose
    blocks get an input of their own (None: all). Returns copies."""
    Xi = np.array(Xi, dtype=float)
    C = np.array(C, dtype=float)
    for members in _members(blocks):
        for rows_g, cols in zip(groups.rows, groups.cols):
            r = rows_g[members]
            if only is not None:
                r = r[only[r]]
            if not len(r):
                continue
            Z = Xi[np.ix_(r, cols)] if extra is None else np.concatenate([Xi[np.ix_(r, cols)], extra[r]], axis=1)
            q, s, _ = np.linalg.svd(Z, full_matrices=False)
            q = q[:, s > 1e-12 * max(float(s[0]) if len(s) else 0.0, 1e-300)]
            if not q.shape[1]:
                continue
            X = Xi[r]
            Xi[r] = X - q @ (q.T @ X)
            C[r] = C[r] - q @ (q.T @ C[r])
            Xi[np.ix_(r, cols)] = 0.0  # exactly: what remains of them is rounding
    return Xi, C


def _fit(X: np.ndarray, C: np.ndarray, per_block: list[np.ndarray], use: np.ndarray) -> np.ndarray:
    """Least-squares weights of the rows of the blocks ``use`` (bool per block)."""
    ix = np.concatenate([rows for rows, u in zip(per_block, use) if u])
    cs = np.sqrt(np.mean(X[ix] ** 2, axis=0))
    cs = np.where(cs > 0, cs, 1.0)
    return np.linalg.lstsq(X[ix] / cs, C[ix], rcond=1e-12)[0] / cs


def _relative(X: np.ndarray, C: np.ndarray, w: np.ndarray, per_block: list[np.ndarray]) -> np.ndarray:
    """Each block's ‖C - Xw‖/‖C‖ over its rows."""
    r = C - X @ w
    return np.array([np.linalg.norm(r[rows]) / max(float(np.linalg.norm(C[rows])), 1e-300) for rows in per_block])


def robust_fit(X: np.ndarray, C: np.ndarray, per_block: list[np.ndarray], keep: float = 0.5,
               steps: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Trimmed least squares over blocks: started from fits of overlapping contiguous stretches of blocks
    (one of them holds no jump; each with rows for three times the unknowns), the best by the mean of its ``keep`` fraction of smallest block residuals,
    then refitted on the blocks it explains best until that set stays (``steps`` at most). Returns the
    weights, each block's relative residual and the blocks kept (bool)."""
    nb = len(per_block)
    h = max(3, int(np.ceil(keep * nb)))
    # a stretch long enough to pin every unknown down thrice over
    per = max(1.0, float(np.mean([len(rows) for rows in per_block])))
    length = min(nb, max(4, nb // 4, int(np.ceil(3 * X.shape[1] / per))))
    best = None
    for first in range(0, max(nb - length, 0) + 1, max(1, length // 2)):
        use = np.zeros(nb, dtype=bool)
        use[first:first + length] = True
        w = _fit(X, C, per_block, use)
        s = _relative(X, C, w, per_block)
        if best is None or np.sort(s)[:h].mean() < np.sort(best[1])[:h].mean():
            best = (w, s)
    w, s = best
    use = np.zeros(nb, dtype=bool)
    for _ in range(steps):
        new = np.zeros(nb, dtype=bool)
        new[np.argsort(s, kind="stable")[:h]] = True
        if np.array_equal(new, use):
            break
        use = new
        w = _fit(X, C, per_block, use)
        s = _relative(X, C, w, per_block)
    return w, s, use


def classify(Xi: np.ndarray, C: np.ndarray, blocks: np.ndarray, groups: InputGroups, z: float,
             extra: np.ndarray | None = None, floor: float = FLOOR, own: bool = True) -> np.ndarray:
    """What each row's block is (:data:`SHARED`, :data:`OWN` or :data:`LEFT_OUT`; int, len(C)), per
    group: judged by :func:`robust_fit` on the rows as they are (the flight's one b), then, for the
    blocks it does not explain, again with an input of their own (``extra``: its trend columns; ``own``
    False: no block gets one, an unexplained block is left out)."""
    code = np.full(len(C), SHARED, dtype=np.int64)
    members = _members(blocks)
    for rows_g in groups.rows:
        per_block = [rows_g[mb] for mb in members]
        if len(per_block) < 4:
            continue
        sub = np.concatenate(per_block)
        cols = np.flatnonzero(np.any(Xi[sub] != 0.0, axis=0))
        weight = np.zeros(len(C))
        for rows in per_block:  # every block weighs the same in the fits that judge them
            weight[rows] = 1.0 / max(float(np.linalg.norm(C[rows])), 1e-300)
        X, Cw = Xi[:, cols] * weight[:, None], C * weight
        w, s, use = robust_fit(X, Cw, per_block)
        ls = np.log(np.maximum(s, 1e-300))
        med = np.median(ls[use])
        limit = med + max(z * 1.4826 * float(np.median(np.abs(ls[use] - med))), np.log(RATIO))
        bad = (ls > limit) & (s > floor)
        if not bad.any():
            continue
        if not own:
            for rows, b in zip(per_block, bad):
                code[rows] = LEFT_OUT if b else SHARED
            continue
        flagged = np.zeros(len(C), dtype=bool)
        for rows, b in zip(per_block, bad):
            flagged[rows] = b
        Xo, Co = within_blocks(Xi, C, blocks, groups, extra, only=flagged)
        so = _relative(Xo[:, cols] * weight[:, None], Co * weight, w, per_block)
        own_limit = med + max(z * 1.4826 * float(np.median(np.abs(ls[use] - med))), np.log(OWN_RATIO))
        still = bad & (np.log(np.maximum(so, 1e-300)) > own_limit) & (so > floor)
        for rows, b, st in zip(per_block, bad, still):
            code[rows] = LEFT_OUT if st else OWN if b else SHARED
    return code


def eliminate(Xi: np.ndarray, C: np.ndarray, Z: np.ndarray | None, mom, layout, block_s: float,  # noqa: ANN001
              trend: bool, code: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The rows of windows ``mom`` (:class:`~controller.learning.model_free.MFMoments`) as ``code`` (from
    :func:`classify`) says: an own block's input eliminated (:func:`within_blocks`, blocks of ``block_s``
    [s], with a trend if ``trend`` and the windows carry ∫kξτ), a left-out block's rows zeroed (so the row
    layout stays that of the windows). ``Z``: instruments' rows of the same windows, transformed alike
    (or None). Returns Ξ, C, Z."""
    blocks = block_index(mom.t0, mom.t1, block_s)
    groups = groups_of(layout, len(mom))
    extra = trend_regressors(mom, blocks, block_s, layout) if trend and mom.Sxt is not None else None
    own = code == OWN
    if own.any():
        Xi, C = within_blocks(Xi, C, blocks, groups, extra, only=own)
        if Z is not None:
            Z = within_blocks(Z, np.zeros(len(Z)), blocks, groups, extra, only=own)[0]
    else:
        Xi, C, Z = np.array(Xi, dtype=float), np.array(C, dtype=float), None if Z is None else np.array(Z)
    bad = code == LEFT_OUT
    Xi[bad], C[bad] = 0.0, 0.0
    if Z is not None:
        Z[bad] = 0.0
    return Xi, C, Z


def classify_windows(Xi: np.ndarray, C: np.ndarray, mom, layout, block_s: float, trend: bool,  # noqa: ANN001
                     z: float) -> np.ndarray:
    """:func:`classify` of the rows Ξ, C of windows ``mom`` (all :data:`SHARED` for z = inf). In the full
    layout (one row per window, 2n nuisance columns per block) no block gets an input of its own: the
    unexplained ones are left out."""
    if not np.isfinite(z):
        return np.full(len(C), SHARED, dtype=np.int64)
    blocks = block_index(mom.t0, mom.t1, block_s)
    extra = trend_regressors(mom, blocks, block_s, layout) if trend and mom.Sxt is not None else None
    return classify(Xi, C, blocks, groups_of(layout, len(mom)), z, extra, own=hasattr(layout, "offset"))
