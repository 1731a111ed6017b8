"""Figures of a fleet study: the spread of the reduction, and what it depends on.

Both return a :class:`matplotlib.figure.Figure` built without ``pyplot``;
:func:`flexpath.report.figures.to_png` renders it.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from .deviation import PARAMETER_GROUPS
from .summary import CLAIM_REDUCTION, rank_correlation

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
    ax.set_title(title or f"{df['variant_seed'].nunique()} robots of the fleet, controller trained on one")
    if vals.size:
        ax.legend(fontsize=8, loc="upper left")
    return fig


def reduction_vs_deviation(df, *, column: str = "reduction_desired_arm", title: str | None = None) -> Figure:
    """Reduction against each parameter group's deviation from the nominal robot, ρ in each panel.

    One scatter panel per group of :data:`~flexpath.fleet.deviation.PARAMETER_GROUPS`,
    one colour per path; the panel title gives Spearman's ρ per path.
    """
    groups = [g for g in PARAMETER_GROUPS if g.column in df]
    ncols = 3
    nrows = max(1, -(-len(groups) // ncols))
    fig = Figure(figsize=(4.2 * ncols, 3.4 * nrows), layout="constrained")
    ok = _ok(df, column)
    paths = list(dict.fromkeys(df["path"]))
    for n, g in enumerate(groups):
        ax = fig.add_subplot(nrows, ncols, n + 1)
        rhos = []
        for k, path in enumerate(paths):
            rows = ok[ok["path"] == path]
            x = rows[g.column].to_numpy(float) * g.scale
            y = rows[column].to_numpy(float) * 100.0
            ax.scatter(x, y, s=12, alpha=0.7, color=_PATH_COLORS[k % len(_PATH_COLORS)], label=path)
            rhos.append(f"ρ={rank_correlation(x, y):+.2f}" if len(paths) == 1 else
                        f"{path} ρ={rank_correlation(x, y):+.2f}")
        ax.axhline(CLAIM_REDUCTION * 100, color="k", ls="--", lw=0.8)
        ax.set_xlabel(g.label, fontsize=8)
        ax.set_ylabel("desired − arm reduction (%)", fontsize=8)
        ax.set_title(f"{g.name}: " + ", ".join(rhos), fontsize=9)
        if n == 0 and len(paths) > 1:
            ax.legend(fontsize=7)
    fig.suptitle(title or "Which tolerance hurts most? (Spearman ρ < 0: reduction falls as the deviation grows)",
                 fontsize=10)
    return fig
