"""The fleet table's summary: how the reduction of the path error spreads over robots.

The headline quantity is the desired − arm rms reduction of the fleet
controller, ``1 − rms_learned / rms_standard`` (the real TCP path error of
Table 1; the paper reports −48 % on its second robot).  Per path the summary
gives its median, 5th and 95th percentile, the worst robot and the share of
robots with a reduction ≥ 50 %; over all paths, the share of robots that
reach 50 % on every path.  Rank correlations (Spearman ρ) of the reduction
with each parameter group's RMS deviation (:mod:`.deviation`), with the
group's most influential per-axis deviation (signed) and with every single
per-axis deviation say which tolerance hurts most: ρ < 0 means the reduction
falls as that deviation grows (for a signed deviation: as the parameter
grows above nominal).
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
from scipy.stats import spearmanr

from flexpath.studies.fleet.deviation import PARAMETER_GROUPS, deviation_columns

__all__ = ["CLAIM_REDUCTION", "summarize", "rank_correlation", "strongest_in_group"]

#: The paper's claim that a fleet study checks: a reduction of at least this.
CLAIM_REDUCTION: float = 0.5


def rank_correlation(x, y) -> float:
    """Spearman's ρ of two samples over the pairs where both are finite; NaN if undefined."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3 or np.ptp(x[ok]) == 0 or np.ptp(y[ok]) == 0:
        return float("nan")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rho = spearmanr(x[ok], y[ok]).statistic
    return float(rho)


def _num(v: Any) -> Any:
    """JSON-safe number: NaN and inf become None."""
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def _spread(df, column: str) -> dict[str, Any]:
    ok = df[df["status"] == "ok"]
    r = ok[column].to_numpy(float)
    r = r[np.isfinite(r)]
    out: dict[str, Any] = {"n": int(r.size)}
    if r.size == 0:
        return out
    # percentiles with linear interpolation between order statistics
    out.update(median=float(np.median(r)), p05=float(np.percentile(r, 5)), p95=float(np.percentile(r, 95)),
               mean=float(np.mean(r)), share_ge_50=float(np.mean(r >= CLAIM_REDUCTION)))
    vals = ok[column].to_numpy(float)
    i = int(np.nanargmin(vals))
    out["worst"] = {"robot": ok["robot"].iloc[i], "variant_seed": int(ok["variant_seed"].iloc[i]),
                    "reduction": float(vals[i])}
    j = int(np.nanargmax(vals))
    out["best"] = {"robot": ok["robot"].iloc[j], "variant_seed": int(ok["variant_seed"].iloc[j]),
                   "reduction": float(vals[j])}
    return out


def strongest_in_group(df, column: str, group) -> tuple[str | None, float]:
    """The per-axis deviation of ``group`` with the largest |ρ| against ``column``, and that ρ.

    With several paths, |ρ| is averaged over the paths and the ρ returned is
    that of all paths pooled.  Picking the largest of 6–12 correlations
    inflates it: with 100 robots, |ρ| ≈ 0.25 can be chance.
    """
    ok = df[df["status"] == "ok"]
    best, best_score = None, -1.0
    for c in group.members(ok.columns):
        per_path = [abs(rank_correlation(rows[c], rows[column])) for _, rows in ok.groupby("path", sort=False)]
        per_path = [r for r in per_path if math.isfinite(r)]
        if per_path and np.mean(per_path) > best_score:
            best, best_score = c, float(np.mean(per_path))
    if best is None:
        return None, float("nan")
    return best, rank_correlation(ok[best], ok[column])


def _correlations(df, column: str, *, top: int = 5) -> dict[str, Any]:
    ok = df[df["status"] == "ok"]
    y = ok[column].to_numpy(float)
    groups = {g.name: rank_correlation(ok[g.column], y) for g in PARAMETER_GROUPS if g.column in ok}
    strongest = {}
    for g in PARAMETER_GROUPS:
        c, rho = strongest_in_group(ok, column, g)
        if c is not None:
            strongest[g.name] = {"parameter": c, "rho": rho}
    single = [(c, rank_correlation(ok[c], y)) for c in deviation_columns(ok.columns)]
    single = sorted((s for s in single if math.isfinite(s[1])), key=lambda s: -abs(s[1]))[:top]
    return {"groups": groups, "group_strongest": strongest,
            "strongest_parameters": [{"parameter": c, "rho": rho} for c, rho in single]}


def _path_summary(df, prefix: str) -> dict[str, Any]:
    col = f"{prefix}reduction_desired_arm"
    out = _spread(df, col)
    ok = df[df["status"] == "ok"]
    who = "controller" if not prefix else "trained"
    for src in ("standard", who):
        c = f"{src}_desired_arm_rms_mm"
        if c in ok and len(ok):
            out[f"{src}_desired_arm_rms_mm_median"] = float(np.nanmedian(ok[c].to_numpy(float)))
    red_dm = f"{prefix}reduction_desired_motor"
    if red_dm in ok and len(ok):
        out["reduction_desired_motor_median"] = float(np.nanmedian(ok[red_dm].to_numpy(float)))
    bound = "reduction_desired_arm_bound"
    if not prefix and bound in ok and np.isfinite(ok[bound].to_numpy(float)).any():  # (not in studies before)
        # what the unit's geometry leaves to any controller of the type (geometry_floor_rms_mm)
        b = _spread(df, bound)
        out["geometry_bound"] = {k: b[k] for k in ("median", "p05", "worst") if k in b}
        out["geometry_floor_rms_mm_median"] = float(np.nanmedian(ok["geometry_floor_rms_mm"].to_numpy(float)))
    out["rank_correlation"] = _correlations(df, col)
    return out


def _all_paths(df, column: str, n_paths: int) -> dict[str, Any]:
    """Robots judged over every path: a robot counts only if all its tasks finished."""
    by_robot = df.groupby("variant_seed", sort=True)
    worst_per_robot = {}
    for seed, rows in by_robot:
        if (rows["status"] == "ok").sum() < n_paths:
            continue
        worst_per_robot[int(seed)] = (float(np.nanmin(rows[column].to_numpy(float))), rows["robot"].iloc[0])
    if not worst_per_robot:
        return {"n_robots": 0}
    mins = np.array([v[0] for v in worst_per_robot.values()])
    seed = min(worst_per_robot, key=lambda s: worst_per_robot[s][0])
    return {"n_robots": len(worst_per_robot), "share_ge_50_on_every_path": float(np.mean(mins >= CLAIM_REDUCTION)),
            "median_of_worst_path": float(np.median(mins)),
            "worst": {"robot": worst_per_robot[seed][1], "variant_seed": seed, "reduction": worst_per_robot[seed][0]}}


def _clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clean(v) for v in obj]
    return _num(obj)


def summarize(df) -> dict[str, Any]:
    """Summary of a fleet table (one row per robot × path, as :func:`flexpath.studies.fleet.run` returns).

    Parameters
    ----------
    df : pandas.DataFrame
        Needs ``robot``, ``variant_seed``, ``path``, ``status`` and the
        reduction and deviation columns.

    Returns
    -------
    dict
        JSON-ready (NaN → None)::

            {"quantity": …, "claim_reduction": 0.5, "n_robots", "n_tasks", "n_failed",
             "paths": {PATH: {"n", "median", "p05", "p95", "mean", "share_ge_50",
                              "worst": {"robot", "variant_seed", "reduction"}, "best": …,
                              "standard_desired_arm_rms_mm_median", "controller_desired_arm_rms_mm_median",
                              "reduction_desired_motor_median",
                              "geometry_bound": {"median", "p05", "worst": {…}},  # 1 − geometry floor / standard
                              "geometry_floor_rms_mm_median",
                              "rank_correlation": {"groups": {GROUP: ρ of the RMS deviation},
                                                   "group_strongest": {GROUP: {"parameter", "rho"}},
                                                   "strongest_parameters": [{"parameter", "rho"}, …]}}},
             "all_paths": {"n_robots", "share_ge_50_on_every_path", "median_of_worst_path", "worst"},
             "trained": {same "paths" / "all_paths" for the per-robot controllers}   # train_per_robot only
             "failures": [{"robot", "variant_seed", "path", "error", "attempts"}]}

        Reductions are fractions (0.62 = −62 % path error).
    """
    paths = list(dict.fromkeys(df["path"]))
    failed = df[df["status"] != "ok"]
    out: dict[str, Any] = {
        "quantity": "desired−arm rms reduction, 1 − learned / standard",
        "claim_reduction": CLAIM_REDUCTION,
        "n_robots": int(df["variant_seed"].nunique()),
        "n_tasks": int(len(df)),
        "n_failed": int(len(failed)),
        "paths": {p: _path_summary(df[df["path"] == p], "") for p in paths},
        "all_paths": _all_paths(df, "reduction_desired_arm", len(paths)),
    }
    if "trained_reduction_desired_arm" in df:
        out["trained"] = {"paths": {p: _path_summary(df[df["path"] == p], "trained_") for p in paths},
                          "all_paths": _all_paths(df, "trained_reduction_desired_arm", len(paths))}
    out["failures"] = [{"robot": r.robot, "variant_seed": int(r.variant_seed), "path": r.path, "error": r.error,
                        "attempts": int(r.attempts)} for r in failed.itertuples()]
    return _clean(out)
