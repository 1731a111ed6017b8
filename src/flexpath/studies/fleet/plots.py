"""Figures of a fleet study: the spread of the reduction, and what it depends on.

Both return a :class:`matplotlib.figure.Figure` built without ``pyplot``;
:func:`flexpath.report.figures.to_png` renders it.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from flexpath.studies.fleet.deviation import PARAMETER_GROUPS
from flexpath.studies.fleet.summary import CLAIM_REDUCTION, rank_correlation, strongest_in_group

__all__ = ["reduction_histogram", "reduction_vs_deviation"]

#: Okabe–Ito colours, one per path.
_PATH_COLORS = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000")


def _ok(df, column: str):
    ok = df[(df["status"] == "ok")]
    return ok[np.isfinite(ok[column].to_numpy(float))]


def reduction_histogram(df, *, column: str = "reduction_desired_arm", title: str | None = None) -> Figure:
    """Histogram of the desired − arm rms reduction over the fleet, one colour per path.

    Parameters
    ----------
    df : pandas.DataFrame
        The fleet table.
    column : str
        Reduction column (fractions); drawn in %.
    """
    fig = Figure(figsize=(7.5, 4.2), layout="constrained")
    ax = fig.add_subplot()
    ok = _ok(df, column)
    vals = ok[column].to_numpy(float) * 100.0
    if vals.size:
        lo, hi = min(vals.min(), CLAIM_REDUCTION * 100) - 2, max(vals.max(), CLAIM_REDUCTION * 100) + 2
        bins = np.linspace(lo, hi, 26)
        for k, path in enumerate(dict.fromkeys(df["path"])):
            r = ok.loc[ok["path"] == path, column].to_numpy(float) * 100.0
            if r.size:
                share = np.mean(r >= CLAIM_REDUCTION * 100)
                ax.hist(r, bins=bins, alpha=0.6, color=_PATH_COLORS[k % len(_PATH_COLORS)],
                        label=f"{path}: median {np.median(r):.0f} %, {100 * share:.0f} % of robots ≥ "
                              f"{100 * CLAIM_REDUCTION:.0f} %")
    ax.axvline(CLAIM_REDUCTION * 100, color="k", ls="--", lw=1)
    ax.set_xlabel("desired − arm rms reduction (%)")
    ax.set_ylabel("robots")
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_title(title or f"{df['variant_seed'].nunique()} robots of the fleet, controller trained on one")
    if vals.size:
        ax.legend(fontsize=8, loc="upper left")
    return fig


def reduction_vs_deviation(df, *, column: str = "reduction_desired_arm", title: str | None = None) -> Figure:
    """Reduction against the deviation from the nominal robot, one panel per parameter group.

    Each panel of :data:`~flexpath.studies.fleet.deviation.PARAMETER_GROUPS` plots the
    group's most influential per-axis deviation, signed
    (:func:`~flexpath.studies.fleet.summary.strongest_in_group`), one colour per
    path, with Spearman's ρ per path in the title; ρ of the
    group's RMS deviation (both signs of a deviation pooled) follows below it.
    """
    groups = [g for g in PARAMETER_GROUPS if g.column in df]
    ncols = 3
    nrows = max(1, -(-len(groups) // ncols))
    fig = Figure(figsize=(4.4 * ncols, 3.5 * nrows), layout="constrained")
    ok = _ok(df, column)
    paths = list(dict.fromkeys(df["path"]))
    for n, g in enumerate(groups):
        ax = fig.add_subplot(nrows, ncols, n + 1)
        param, _ = strongest_in_group(ok, column, g)
        xcol = param or g.column
        rhos = []
        for k, path in enumerate(paths):
            rows = ok[ok["path"] == path]
            x = rows[xcol].to_numpy(float) * g.scale
            y = rows[column].to_numpy(float) * 100.0
            ax.scatter(x, y, s=12, alpha=0.7, color=_PATH_COLORS[k % len(_PATH_COLORS)], label=path)
            rho = rank_correlation(x, y)
            rhos.append(f"ρ={rho:+.2f}" if len(paths) == 1 else f"{_short(path)} ρ={rho:+.2f}")
        rho_rms = rank_correlation(ok[g.column], ok[column])
        ax.xaxis.set_major_locator(MaxNLocator(5))
        ax.axhline(CLAIM_REDUCTION * 100, color="k", ls="--", lw=0.8)
        ax.set_xlabel(f"{xcol} ({g.unit} from nominal)" if param else g.label, fontsize=8)
        ax.set_ylabel("desired − arm reduction (%)", fontsize=8)
        ax.set_title(f"{g.name}: " + ", ".join(rhos) + f"\n(RMS deviation of the group: ρ={rho_rms:+.2f})",
                     fontsize=9)
        if n == 0 and len(paths) > 1:
            ax.legend(fontsize=7, loc="upper right")
    fig.suptitle(title or "Which tolerance hurts most? Each group's most influential deviation "
                 "(Spearman ρ < 0: the reduction falls as the value grows)", fontsize=10)
    return fig


def _short(path: str, n: int = 16) -> str:
    return path if len(path) <= n else "…" + path[-(n - 1):]
