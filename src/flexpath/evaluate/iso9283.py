"""ISO 9283 path criteria: path accuracy ``AT_p`` and path repeatability ``RT_p``.

Written from secondary descriptions of ISO 9283 (the standard text is not
public).  For each point ``j`` of the commanded path, with position ``x_cj``
and unit tangent ``t_j``, the plane normal to the commanded path through
``x_cj`` is intersected with each of the ``n`` attained paths, giving points
``y_ij`` (i = 1..n).  Then

    ȳ_j    = (1/n) Σ_i y_ij                       barycentre of the intersections
    AT_pj  = |ȳ_j − x_cj|                         path accuracy at point j
    l_ij   = |y_ij − ȳ_j|
    l̄_j    = (1/n) Σ_i l_ij
    S_lj   = sqrt(Σ_i (l_ij − l̄_j)² / (n − 1))
    RT_pj  = l̄_j + 3 S_lj                         path repeatability at point j

    AT_p = max_j AT_pj,     RT_p = max_j RT_pj.

The attained paths are sampled; between samples they are interpolated
linearly (the polyline, default) or by a uniform Catmull-Rom cubic through
four neighbouring samples (``interpolation="cubic"``, much smaller chord
error on small fast circles).  A time-synchronous variant
(``method="time"``, ``y_ij = x_i(j)``) is offered for comparison: it counts
along-path lag and clock skew as error, the plane intersection does not.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from flexpath.conventions import CYCLE_S, M_TO_MM
from flexpath.evaluate.metrics import V_MIN_M_S, motion_direction

__all__ = ["Iso9283Result", "iso9283_path", "plane_crossings"]

logger = logging.getLogger(__name__)

#: Default largest distance of an accepted plane crossing from its commanded point, m.
MAX_DISTANCE_M: float = 0.02


@dataclass(frozen=True, eq=False)
class Iso9283Result:
    """ISO 9283 path accuracy and repeatability of n repeated runs.

    Attributes
    ----------
    at_p_mm : float
        Path accuracy ``AT_p = max_j |ȳ_j − x_cj|`` over the complete points, mm.
    rt_p_mm : float
        Path repeatability ``RT_p = max_j (l̄_j + 3 S_lj)`` over the complete
        points, mm; NaN for a single run.
    points : (m,) ndarray of int
        Indices of the evaluated points into the commanded path.
    barycentre : (m, 3) ndarray
        ``ȳ_j``, m (NaN where no run gave an intersection).
    ap_mm : (m,) ndarray
        ``AT_pj``, mm.
    l_mean_mm, s_l_mm, rt_mm : (m,) ndarray
        ``l̄_j``, ``S_lj``, ``RT_pj``, mm.
    n_crossings : (m,) ndarray of int
        Runs that gave an intersection at each point.
    n_runs : int
        Number of attained runs ``n``.
    method : str
        ``"plane"`` or ``"time"``.
    interpolation : str
        ``"linear"`` or ``"cubic"`` (plane method only).
    """

    at_p_mm: float
    rt_p_mm: float
    points: np.ndarray
    barycentre: np.ndarray
    ap_mm: np.ndarray
    l_mean_mm: np.ndarray
    s_l_mm: np.ndarray
    rt_mm: np.ndarray
    n_crossings: np.ndarray
    n_runs: int
    method: str
    interpolation: str

    @property
    def complete(self) -> np.ndarray:
        """(m,) bool: points crossed by every run (the ones AT_p, RT_p use)."""
        return self.n_crossings == self.n_runs

    def to_dict(self) -> dict[str, float | int | str]:
        """Scalars: ``at_p_mm``, ``rt_p_mm``, ``n_runs``, ``n_points``, ``n_complete``, …"""
        return {
            "at_p_mm": float(self.at_p_mm),
            "rt_p_mm": float(self.rt_p_mm),
            "n_runs": int(self.n_runs),
            "n_points": int(self.points.size),
            "n_complete": int(self.complete.sum()),
            "method": self.method,
            "interpolation": self.interpolation,
        }


def _catmull_rom_root(
    P0: np.ndarray, P1: np.ndarray, P2: np.ndarray, P3: np.ndarray,
    t: np.ndarray, p: np.ndarray, lam0: np.ndarray, *, iters: int = 30,
) -> np.ndarray:
    """Parameter λ in [0, 1] where the Catmull-Rom segment P1→P2 meets the plane.

    Safeguarded Newton on the cubic ``d(λ) = t · (C(λ) − p)``, which has
    opposite signs (or a zero) at λ = 0 and 1.  All arrays (K, 3) / (K,).
    """
    # C(λ) = ½ [2P1 + (P2 − P0) λ + (2P0 − 5P1 + 4P2 − P3) λ² + (−P0 + 3P1 − 3P2 + P3) λ³]
    c0 = np.einsum("kj,kj->k", t, P1 - p)
    c1 = 0.5 * np.einsum("kj,kj->k", t, P2 - P0)
    c2 = 0.5 * np.einsum("kj,kj->k", t, 2 * P0 - 5 * P1 + 4 * P2 - P3)
    c3 = 0.5 * np.einsum("kj,kj->k", t, -P0 + 3 * P1 - 3 * P2 + P3)
    d_end = c0 + c1 + c2 + c3  # d(1)
    lo = np.zeros_like(lam0)
    hi = np.ones_like(lam0)
    d_lo = c0
    lam = np.clip(lam0, 0.0, 1.0)
    done = (c0 == 0.0) | (d_end == 0.0)
    lam = np.where(c0 == 0.0, 0.0, np.where(d_end == 0.0, 1.0, lam))
    for _ in range(iters):
        d = c0 + lam * (c1 + lam * (c2 + lam * c3))
        done = done | (d == 0.0)
        # keep the bracket [lo, hi] around the sign change
        same = np.sign(d) == np.sign(d_lo)
        lo = np.where(same, lam, lo)
        d_lo = np.where(same, d, d_lo)
        hi = np.where(same, hi, lam)
        dd = c1 + lam * (2.0 * c2 + 3.0 * lam * c3)
        with np.errstate(divide="ignore", invalid="ignore"):
            newton = lam - d / dd
        ok = np.isfinite(newton) & (newton >= lo) & (newton <= hi)
        lam = np.where(done, lam, np.where(ok, newton, 0.5 * (lo + hi)))
    return lam


def plane_crossings(
    x_points: np.ndarray,
    normals: np.ndarray,
    x_run: np.ndarray,
    *,
    max_distance_m: float = MAX_DISTANCE_M,
    interpolation: str = "linear",
    sample_index: np.ndarray | None = None,
    window: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest crossing of a sampled path with the planes through given points.

    Parameters
    ----------
    x_points : (m, 3) ndarray
        Points the planes pass through (commanded path points), m.
    normals : (m, 3) ndarray
        Unit plane normals (commanded tangents).
    x_run : (M, 3) ndarray
        Attained path samples, m; NaN rows break the path (segments touching
        them are not used).
    max_distance_m : float, keyword-only
        Crossings farther than this from their point are ignored, m.
    interpolation : {"linear", "cubic"}, keyword-only
        Between samples, the polyline or a uniform Catmull-Rom cubic.
    sample_index : (m,) ndarray of int, optional, keyword-only
        Sample of the run expected near each point (same clock); with
        ``window`` only segments ``x_k → x_k+1`` with
        ``|k − sample_index_j| <= window`` are considered.
    window : int, optional, keyword-only
        Half width of that search window, samples.

    Returns
    -------
    y : (m, 3) ndarray
        For each plane, the crossing of the attained path nearest to its
        point, m; NaN where there is none within ``max_distance_m``.
    passes : (m,) ndarray of int
        Separate visits of the attained path near each point that cross its
        plane within ``max_distance_m`` (a visit ends when the path leaves
        the search ball; jitter at a standstill is one visit).  More than 1
        means the path comes back (a repeated circle): the nearest crossing
        may then belong to another pass, use ``window``.

    Notes
    -----
    A segment ``x_k → x_k+1`` crosses plane ``j`` where the signed distances
    ``d = t_j · (x − x_cj)`` of its ends have opposite signs (or one is 0):

        y = x_k + λ (x_k+1 − x_k),    λ = d_k / (d_k − d_k+1).

    Candidate segments come from a k-d tree of the samples within
    ``max_distance_m + L_max / 2`` of each point (``L_max`` the longest
    segment), so the cost is O((m + M) log M + candidates), not O(m · M).
    The nearest candidate is chosen with the linear crossing; with
    ``interpolation="cubic"`` its λ is then refined on the cubic.
    """
    if interpolation not in ("linear", "cubic"):
        raise ValueError(f"interpolation must be 'linear' or 'cubic', got {interpolation!r}")
    if (sample_index is None) != (window is None):
        raise ValueError("sample_index and window go together; pass both or neither")
    p_all = np.asarray(x_points, dtype=float)
    t_all = np.asarray(normals, dtype=float)
    X = np.asarray(x_run, dtype=float)
    m = p_all.shape[0]
    y = np.full((m, 3), np.nan)
    passes = np.zeros(m, dtype=np.int64)
    M = X.shape[0]
    if M < 2 or m == 0:
        return y, passes
    finite = np.isfinite(X).all(axis=1)
    seg_ok = finite[:-1] & finite[1:]
    if not seg_ok.any():
        return y, passes
    idx_f = np.flatnonzero(finite)
    seg_len = np.linalg.norm(X[1:] - X[:-1], axis=1)
    radius = max_distance_m + 0.5 * float(seg_len[seg_ok].max())
    tree = cKDTree(X[idx_f])
    near = tree.query_ball_point(p_all, r=radius, return_sorted=False)
    counts = np.fromiter((len(v) for v in near), dtype=np.int64, count=m)
    if counts.sum() == 0:
        return y, passes
    vert = idx_f[np.fromiter(itertools.chain.from_iterable(near), dtype=np.int64)]
    pid = np.repeat(np.arange(m), counts)
    # visits: maximal runs of consecutive samples inside the ball around each point
    vkey = np.unique(pid * M + vert)
    vp, vv = vkey // M, vkey % M
    visit = np.cumsum(np.concatenate([[True], (np.diff(vp) != 0) | (np.diff(vv) > 1)])) - 1
    # segments (v−1, v) and (v, v+1) of every nearby sample v
    seg = np.concatenate([vert - 1, vert])
    pid = np.concatenate([pid, pid])
    keep = (seg >= 0) & (seg < M - 1)
    seg, pid = seg[keep], pid[keep]
    keep = seg_ok[seg]
    if window is not None:
        k_exp = np.asarray(sample_index, dtype=np.int64)[pid]
        keep &= np.abs(seg - k_exp) <= int(window)
    seg, pid = seg[keep], pid[keep]
    key = np.unique(pid * (M - 1) + seg)  # sorted by (point, segment)
    pid, seg = key // (M - 1), key % (M - 1)

    p, t = p_all[pid], t_all[pid]
    A, B = X[seg], X[seg + 1]
    # d = t_j · (x − x_cj) at both ends
    d0 = np.einsum("kj,kj->k", t, A - p)
    d1 = np.einsum("kj,kj->k", t, B - p)
    cross = (d0 * d1 <= 0.0) & (d0 != d1)
    pid, seg, p, t, A, B, d0, d1 = (a[cross] for a in (pid, seg, p, t, A, B, d0, d1))
    # λ = d_k / (d_k − d_k+1),  y = x_k + λ (x_k+1 − x_k)
    lam = d0 / (d0 - d1)
    Y = A + lam[:, None] * (B - A)
    dist = np.linalg.norm(Y - p, axis=1)
    close = dist <= max_distance_m
    if not close.any():
        return y, passes
    pid, seg, p, t, A, B, lam, Y, dist = (
        a[close] for a in (pid, seg, p, t, A, B, lam, Y, dist)
    )
    # passes: crossings during different visits of the ball (the path left it in between)
    pos = np.searchsorted(vkey, pid * M + seg)
    found = (pos < vkey.size) & (vkey[np.minimum(pos, vkey.size - 1)] == pid * M + seg)
    pos = np.where(found, pos, np.searchsorted(vkey, pid * M + seg + 1))
    pass_key = np.unique(pid * (visit[-1] + 1) + visit[pos])
    passes = np.bincount(pass_key // (visit[-1] + 1), minlength=m)
    # nearest crossing per point: sort by (point, distance), take the first of each point
    order = np.lexsort((dist, pid))
    first = order[np.concatenate([[True], np.diff(pid[order]) != 0])]
    pid, seg, p, t, A, B, lam, Y = (a[first] for a in (pid, seg, p, t, A, B, lam, Y))

    if interpolation == "cubic":
        prev = seg - 1
        nxt = seg + 2
        has_prev = prev >= 0
        has_prev[has_prev] = finite[prev[has_prev]]
        has_next = nxt < M
        has_next[has_next] = finite[nxt[has_next]]
        # missing neighbours: duplicate the segment's end (the cubic degrades gracefully)
        P0 = np.where(has_prev[:, None], X[np.clip(prev, 0, M - 1)], A)
        P3 = np.where(has_next[:, None], X[np.clip(nxt, 0, M - 1)], B)
        lam = _catmull_rom_root(P0, A, B, P3, t, p, lam)
        l1, l2, l3 = lam[:, None], lam[:, None] ** 2, lam[:, None] ** 3
        Y = 0.5 * (
            2 * A + (B - P0) * l1 + (2 * P0 - 5 * A + 4 * B - P3) * l2
            + (-P0 + 3 * A - 3 * B + P3) * l3
        )
    y[pid] = Y
    return y, passes


def _as_runs(runs: np.ndarray | Sequence[np.ndarray]) -> list[np.ndarray]:
    """Validate the attained runs: (n, N, 3) array or a list of (N_i, 3)."""
    if isinstance(runs, np.ndarray):
        if runs.ndim != 3 or runs.shape[2] != 3:
            raise ValueError(f"runs as an array must have shape (n, N, 3) in m, got {runs.shape}")
        out = [np.asarray(r, dtype=float) for r in runs]
    else:
        out = [np.asarray(r, dtype=float) for r in runs]
    if not out:
        raise ValueError("runs is empty; pass at least one attained path")
    for i, r in enumerate(out):
        if r.ndim != 2 or r.shape[1] != 3 or r.shape[0] < 2:
            raise ValueError(f"run {i} must have shape (N_i >= 2, 3) in m, got {r.shape}")
    return out


def iso9283_path(
    x_commanded: np.ndarray,
    runs: np.ndarray | Sequence[np.ndarray],
    *,
    method: str = "plane",
    interpolation: str = "linear",
    points: np.ndarray | None = None,
    cycle_s: float = CYCLE_S,
    v_min: float = V_MIN_M_S,
    max_distance_m: float = MAX_DISTANCE_M,
    window_s: float | None = None,
) -> Iso9283Result:
    """ISO 9283 path accuracy ``AT_p`` and repeatability ``RT_p`` of repeated runs.

    Parameters
    ----------
    x_commanded : (N, 3) ndarray
        Commanded path, m, sampled every ``cycle_s``.
    runs : (n, N, 3) ndarray or sequence of (N_i, 3) ndarray
        The ``n`` attained paths, m (NaN rows = missing samples).
    method : {"plane", "time"}, keyword-only
        ``"plane"``: intersect each attained path with the plane normal to the
        commanded path at each point (the ISO definition).  ``"time"``:
        time-synchronous samples ``y_ij = x_i(j)`` (needs ``N_i = N``).
    interpolation : {"linear", "cubic"}, keyword-only
        Attained path between samples for ``method="plane"``.
    points : (m,) ndarray of int, optional, keyword-only
        Indices of the commanded points to evaluate; default all.
    cycle_s : float, keyword-only
        Sampling cycle of ``x_commanded``, s (only for the standstill test of
        the tangent, see :func:`flexpath.evaluate.motion_direction`).
    v_min : float, keyword-only
        Speed at or below which the commanded tangent is held, m/s.
    max_distance_m : float, keyword-only
        Plane crossings farther than this from the commanded point are
        ignored, m (keeps the far side of a small circle out).
    window_s : float, optional, keyword-only
        For ``method="plane"``: only search the attained samples within
        ``window_s`` of the commanded point's time (runs on the commanded
        clock, starting together).  Needed when the path passes the same
        place more than once (repeated circles); otherwise the nearest
        crossing may come from another pass and bias ``AT_p`` low.  Default
        None: the whole run (a warning is logged when several passes are
        found).

    Returns
    -------
    Iso9283Result
        ``AT_p``, ``RT_p`` over the points crossed by all runs, plus the
        per-point arrays.

    Raises
    ------
    ValueError
        On bad shapes, ``method="time"`` with runs of another length, or if
        no point is crossed by all runs.

    Notes
    -----
    Equations in the module docstring.  Among several crossings the one
    nearest to the commanded point is taken.  ``S_l`` uses ``n − 1``; with a single
    run ``RT_p`` is NaN.  Points where some run has no intersection (path
    ends, gaps in the data) are left out of the maxima and counted.  Cost
    O(n (N + M) log M) for the plane method.
    """
    if method not in ("plane", "time"):
        raise ValueError(f"method must be 'plane' or 'time', got {method!r}")
    xc = np.asarray(x_commanded, dtype=float)
    if xc.ndim != 2 or xc.shape[1] != 3:
        raise ValueError(f"x_commanded must have shape (N, 3) in m, got {xc.shape}")
    run_list = _as_runs(runs)
    n_cmd = xc.shape[0]
    n = len(run_list)
    tangent = motion_direction(xc, cycle_s, v_min=v_min)
    if points is None:
        pts = np.arange(n_cmd)
    else:
        pts = np.asarray(points)
        if pts.ndim != 1 or not np.issubdtype(pts.dtype, np.integer):
            raise ValueError("points must be a 1-D array of integer indices into x_commanded")
        if pts.size == 0 or pts.min() < -n_cmd or pts.max() >= n_cmd:
            raise ValueError(f"points must be non-empty indices in [0, {n_cmd}), got {pts!r}")
        pts = pts % n_cmd
    p = xc[pts]
    tn = tangent[pts]
    m = pts.size

    if window_s is not None and not window_s > 0:
        raise ValueError(f"window_s must be > 0 s or None, got {window_s!r}")
    window = None if window_s is None else int(np.ceil(window_s / cycle_s))
    Y = np.full((n, m, 3), np.nan)
    max_passes = 0
    for i, X in enumerate(run_list):
        if method == "time":
            if X.shape[0] != n_cmd:
                raise ValueError(
                    f"method='time' needs runs of the commanded length N={n_cmd}; run {i} has "
                    f"{X.shape[0]} samples (use method='plane')"
                )
            Y[i] = X[pts]
        else:
            Y[i], passes = plane_crossings(
                p, tn, X, max_distance_m=max_distance_m, interpolation=interpolation,
                sample_index=None if window is None else pts, window=window,
            )
            max_passes = max(max_passes, int(passes.max()))
    if max_passes > 1:
        logger.warning(
            "an attained path passes up to %d times through the normal plane of a commanded "
            "point within max_distance_m=%g m; the nearest crossing may be from another pass: "
            "set window_s (e.g. a fraction of the time to come back) or lower max_distance_m",
            max_passes, max_distance_m,
        )

    valid = np.isfinite(Y).all(axis=2)  # (n, m)
    count = valid.sum(axis=0)
    Yz = np.where(valid[:, :, None], Y, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        # ȳ_j = mean_i y_ij
        G = Yz.sum(axis=0) / count[:, None]
        # AT_pj = |ȳ_j − x_cj|
        ap = np.linalg.norm(G - p, axis=1)
        # l_ij = |y_ij − ȳ_j|,  l̄_j = mean_i l_ij
        l = np.where(valid, np.linalg.norm(Y - G[None], axis=2), 0.0)
        l_mean = l.sum(axis=0) / count
        # S_lj = sqrt(Σ_i (l_ij − l̄_j)² / (n − 1))
        dev2 = np.where(valid, (l - l_mean[None]) ** 2, 0.0)
        s_l = np.where(count >= 2, np.sqrt(dev2.sum(axis=0) / (count - 1)), np.nan)
    # RT_pj = l̄_j + 3 S_lj
    rt = l_mean + 3.0 * s_l

    complete = count == n
    if not complete.any():
        raise ValueError(
            f"no evaluated point is crossed by all {n} runs within max_distance_m="
            f"{max_distance_m:g} m; check that the runs follow the commanded path "
            "(same frame, units m) or increase max_distance_m"
        )
    n_incomplete = int(m - complete.sum())
    if n_incomplete:
        logger.info("%d of %d points lack an intersection in some run; left out", n_incomplete, m)
    at_p = float(ap[complete].max()) * M_TO_MM
    rt_p = float(rt[complete].max()) * M_TO_MM if n >= 2 else float("nan")
    return Iso9283Result(
        at_p_mm=at_p,
        rt_p_mm=rt_p,
        points=pts,
        barycentre=G,
        ap_mm=ap * M_TO_MM,
        l_mean_mm=l_mean * M_TO_MM,
        s_l_mm=s_l * M_TO_MM,
        rt_mm=rt * M_TO_MM,
        n_crossings=count,
        n_runs=n,
        method=method,
        interpolation=interpolation if method == "plane" else "none",
    )
