"""Matplotlib figures of the demo report (the analogs of the paper's Figures 3, 7–9).

Every function returns a :class:`matplotlib.figure.Figure` built without
``pyplot`` (no global state, no display needed); :func:`to_png` renders it.
Positions come in as ``(N, 3)`` arrays in m (robot base frame) and are drawn
in mm.

The paper zooms into the small circle of the reference path, where the path
deviations occur.  Deviations of a millimetre on an 80 mm circle are hard to
see at true scale, so each circle figure has two panels:

* **true scale**: the circle in the plane of motion (mm, equal axes), with an
  inset that magnifies a 12 mm window where the deviations are largest;
* **radial deviation**: a polar plot around the circle whose radius is the
  radial deviation ``|p − c| − R`` from the desired circle (mm; + outward),
  i.e. the deviation exaggerated and read off in mm.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from matplotlib.figure import Figure

from flexpath.conventions import M_TO_MM

__all__ = [
    "CircleGeometry",
    "Trace",
    "circle_geometry",
    "radial_deviation",
    "synchronous_deviation",
    "circle_lag_s",
    "circle_figure",
    "error_along_path_figure",
    "learning_figure",
    "paths_figure",
    "to_png",
    "COLORS",
]

#: Colour-blind-safe colours (Okabe–Ito) used consistently across figures.
COLORS: dict[str, str] = {
    "desired": "#000000",
    "motor": "#0072B2",
    "arm": "#D55E00",
    "standard": "#0072B2",
    "universal": "#E69F00",
    "explicit": "#009E73",
    "explicit-circles": "#CC79A7",
}

#: Resolution of the PNG files, dots per inch.
DPI: int = 110

#: Side of the magnified true-scale window, mm.
INSET_MM: float = 12.0


@dataclass(frozen=True)
class Trace:
    """One curve of a figure.

    Attributes
    ----------
    label : str
        Legend text.
    x : (N, 3) ndarray
        Positions, m, on the time axis of the desired path.
    color : str
    linestyle : str
        Matplotlib line style (``"-"``, ``":"``, ``"--"``).
    marker : str or None
        Marker at every sample (the paper's o, +, *), or None.
    """

    label: str
    x: np.ndarray
    color: str
    linestyle: str = "-"
    marker: str | None = None


@dataclass(frozen=True)
class CircleGeometry:
    """The small circle of a desired path, found from its curvature.

    Attributes
    ----------
    start, stop : int
        Samples ``start:stop`` of the circle (largest contiguous run of high
        curvature).
    center : (3,) ndarray
        Centre, m.
    radius : float
        Radius, m.
    normal, u, v : (3,) ndarrays
        Unit normal of the circle's plane and in-plane axes (``v = normal × u``);
        for a horizontal circle ``u = e_x``, ``v = e_y``, ``normal = e_z``.
    axis_labels : (str, str)
        Names of the in-plane axes for plots (``"x"``, ``"y"`` when horizontal).
    """

    start: int
    stop: int
    center: np.ndarray
    radius: float
    normal: np.ndarray
    u: np.ndarray
    v: np.ndarray
    axis_labels: tuple[str, str]

    def in_plane(self, x: np.ndarray) -> np.ndarray:
        """In-plane coordinates (N, 2) of positions (N, 3), m, relative to the centre."""
        d = np.asarray(x, float) - self.center
        return np.stack([d @ self.u, d @ self.v], axis=1)


def circle_geometry(x_desired: np.ndarray, cycle_s: float, *, v_min: float = 0.05,
                    threshold: float = 0.5) -> CircleGeometry:
    """Locate and fit the circle of highest curvature in a desired path.

    Parameters
    ----------
    x_desired : (N, 3) ndarray
        Desired TCP positions, m.
    cycle_s : float
        Sampling cycle, s.
    v_min : float
        Samples slower than this (m/s) do not count (curvature undefined at rest).
    threshold : float
        A sample belongs to the circle if its curvature exceeds this fraction
        of the path's largest curvature.

    Returns
    -------
    CircleGeometry

    Raises
    ------
    ValueError
        If the path has no curved part moving faster than ``v_min``.

    Notes
    -----
    Curvature ``κ = |ẋ × ẍ| / |ẋ|³`` from central differences; the plane is the
    least-squares plane of the circle's samples (SVD); centre and radius from
    the algebraic circle fit in that plane,
    ``2 p·c + d = |p|²``, ``R = sqrt(d + |c|²)``.  Cost O(N).
    """
    x = np.asarray(x_desired, float)
    vel = np.gradient(x, cycle_s, axis=0)
    acc = np.gradient(vel, cycle_s, axis=0)
    speed = np.linalg.norm(vel, axis=1)
    moving = speed > v_min
    # κ = |ẋ × ẍ| / |ẋ|³
    kappa = np.zeros(len(x))
    kappa[moving] = np.linalg.norm(np.cross(vel[moving], acc[moving]), axis=1) / speed[moving] ** 3
    if not moving.any() or kappa.max() <= 0:
        raise ValueError("the desired path has no curved part in motion; the circle figures need a path with a circle")
    high = moving & (kappa > threshold * kappa.max())
    # largest contiguous run of high curvature
    edges = np.diff(np.concatenate([[0], high.astype(int), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    i = int(np.argmax(stops - starts))
    start, stop = int(starts[i]), int(stops[i])
    pts = x[start:stop]
    mean = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - mean)
    normal = vt[2]
    ref = np.array([0.0, 0.0, 1.0]) if abs(normal[2]) > 0.9 else np.array([1.0, 0.0, 0.0])
    if normal @ ref < 0:
        normal = -normal
    horizontal = abs(normal[2]) > 0.9
    e_u = np.array([1.0, 0.0, 0.0]) if horizontal else np.array([0.0, 1.0, 0.0])
    u = e_u - (e_u @ normal) * normal
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    labels = ("x", "y") if horizontal else ("y", "z") if abs(normal[0]) > 0.9 else ("u", "v")
    p = np.stack([(pts - mean) @ u, (pts - mean) @ v], axis=1)
    # 2 p·c + d = |p|²   (least squares in c, d)
    A = np.column_stack([2 * p, np.ones(len(p))])
    sol, *_ = np.linalg.lstsq(A, np.sum(p**2, axis=1), rcond=None)
    c2, d = sol[:2], sol[2]
    radius = float(np.sqrt(d + c2 @ c2))
    center = mean + c2[0] * u + c2[1] * v
    return CircleGeometry(start=start, stop=stop, center=center, radius=radius, normal=normal, u=u, v=v,
                          axis_labels=labels)


def radial_deviation(x: np.ndarray, geometry: CircleGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Angle around the circle and radial deviation from it.

    Parameters
    ----------
    x : (N, 3) ndarray
        Positions, m.
    geometry : CircleGeometry

    Returns
    -------
    phi : (N,) ndarray
        Angle in the circle's plane from ``u`` towards ``v``, rad.
    deviation_mm : (N,) ndarray
        ``|p − c| − R``, mm; positive outward (the circle run too large).
    """
    p = geometry.in_plane(x)
    return np.arctan2(p[:, 1], p[:, 0]), (np.linalg.norm(p, axis=1) - geometry.radius) * M_TO_MM


def to_png(fig: Figure, *, dpi: int = DPI) -> bytes:
    """Render a figure as PNG bytes."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    return buf.getvalue()


def _style(ax) -> None:
    ax.grid(True, color="#dddddd", linewidth=0.6)
    ax.set_axisbelow(True)


def _plot_kw(tr: Trace, *, marker_size: float = 5.0) -> dict:
    return dict(color=tr.color, linestyle=tr.linestyle, marker=tr.marker, markersize=marker_size,
                linewidth=1.6 if tr.marker is None else 1.0, label=tr.label,
                markerfacecolor="none" if tr.marker == "o" else tr.color)


def synchronous_deviation(x: np.ndarray, x_desired: np.ndarray,
                          geometry: CircleGeometry) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Deviation from the desired point *at the same sample*, split along the circle.

    Parameters
    ----------
    x, x_desired : (N, 3) ndarray
        Positions and desired positions on one time axis, m.
    geometry : CircleGeometry

    Returns
    -------
    angle_deg : (N,) ndarray
        Angle of the desired point around the circle, deg, unwrapped, starting in [0, 360).
    radial_mm : (N,) ndarray
        ``(x − x_d) · r̂_d``, mm: + = outward of the desired point (r̂_d the unit
        vector from the centre to it).
    out_of_plane_mm : (N,) ndarray
        ``(x − x_d) · n``, mm: + = along the circle's normal (up for a horizontal circle).

    Notes
    -----
    These two components span the plane normal to the motion on a circle:
    they are what Table 1 counts (the along-track lag is left out).  A lag
    along a circle of radius R still shows in the radial component as the
    chord's sagitta ``≈ −s²/(2R)`` for a lag of arc length ``s``.
    """
    pd = geometry.in_plane(x_desired)
    r_hat = pd / np.linalg.norm(pd, axis=1, keepdims=True)
    diff = np.asarray(x, float) - np.asarray(x_desired, float)
    d_uv = np.stack([diff @ geometry.u, diff @ geometry.v], axis=1)
    angle = np.unwrap(np.arctan2(pd[:, 1], pd[:, 0]))
    angle_deg = np.rad2deg(angle)
    angle_deg -= 360.0 * np.floor(angle_deg[0] / 360.0)
    return angle_deg, np.sum(d_uv * r_hat, axis=1) * M_TO_MM, (diff @ geometry.normal) * M_TO_MM


def circle_lag_s(x: np.ndarray, x_desired: np.ndarray, geometry: CircleGeometry, cycle_s: float, *,
                 max_lag_s: float = 0.15, step_s: float = 0.0005) -> float:
    """Time by which ``x`` trails the desired path on the circle, s.

    The shift ``τ`` in ``[−max_lag_s, max_lag_s]`` (grid ``step_s``) that
    minimises ``Σ_k |x(k) − x_d(t_k − τ)|²`` over the circle's samples, with
    ``x_d`` interpolated linearly.  Cost O(N · max_lag_s / step_s).
    """
    t = np.arange(len(x_desired)) * cycle_s
    sl = slice(geometry.start, geometry.stop)
    taus = np.arange(-max_lag_s, max_lag_s + step_s / 2, step_s)
    cost = np.empty(len(taus))
    for i, tau in enumerate(taus):
        shifted = np.stack([np.interp(t[sl] - tau, t, x_desired[:, j]) for j in range(3)], axis=1)
        cost[i] = np.sum((x[sl] - shifted) ** 2)
    return float(taus[int(np.argmin(cost))])


def circle_figure(traces: Sequence[Trace], geometry: CircleGeometry, *, title: str,
                  margin_s: float = 0.06, cycle_s: float) -> Figure:
    """The circle zoomed: shape at true scale and exaggerated, and the error Table 1 counts.

    Parameters
    ----------
    traces : sequence of Trace
        The first one is the reference (the desired path, solid black).
    geometry : CircleGeometry
        The circle (from :func:`circle_geometry` of the desired path).
    title : str
        Figure title.
    margin_s : float
        Samples this long before and after the circle are drawn in the
        true-scale panel too, s.
    cycle_s : float
        Sampling cycle, s.

    Returns
    -------
    matplotlib.figure.Figure
        Four panels: (a) true scale with a magnified inset; (b) polar plot of
        the radial distance from the centre minus R (the shape, independent
        of timing); (c), (d) the deviation from the desired point at the same
        sample, radial and out of plane, against the angle around the circle.
    """
    m = int(round(margin_s / cycle_s))
    sl = slice(max(geometry.start - m, 0), geometry.stop + m)
    circ = slice(geometry.start, geometry.stop)
    fig = Figure(figsize=(12.0, 10.0), layout="constrained")
    gs = fig.add_gridspec(2, 2, height_ratios=[1.55, 1.0])
    ax = fig.add_subplot(gs[0, 0])
    pax = fig.add_subplot(gs[0, 1], projection="polar")
    rax = fig.add_subplot(gs[1, 0])
    zax = fig.add_subplot(gs[1, 1], sharey=rax)
    fig.suptitle(title, fontsize=14, fontweight="bold")
    c_mm = np.array([geometry.center @ geometry.u, geometry.center @ geometry.v]) * M_TO_MM
    ref_tr, others = traces[0], traces[1:]

    # --- (a) true scale, in the plane of the circle (absolute coordinates, mm) ---
    planes = [geometry.in_plane(tr.x[sl]) * M_TO_MM + c_mm for tr in traces]
    for tr, p in zip(traces, planes):
        ax.plot(p[:, 0], p[:, 1], **_plot_kw(tr, marker_size=4.0))
    ax.set_aspect("equal")
    r_mm = geometry.radius * M_TO_MM
    lim = r_mm * 1.22
    ax.set_xlim(c_mm[0] - lim, c_mm[0] + lim)
    ax.set_ylim(c_mm[1] - lim, c_mm[1] + lim)
    ax.set_xlabel(f"{geometry.axis_labels[0]}, mm")
    ax.set_ylabel(f"{geometry.axis_labels[1]}, mm")
    ax.set_title("(a) true scale; inset magnified", fontsize=11)
    _style(ax)
    devs = [radial_deviation(tr.x[circ], geometry) for tr in traces]
    if others:
        # inset: a window of INSET_MM where the shape deviates most from the desired circle,
        # placed inside the circle (empty at true scale)
        shape = np.array([np.abs(d - devs[0][1]) for _, d in devs[1:]])
        n_c = shape.shape[1]
        inner = slice(n_c // 8, n_c - n_c // 8)  # away from the blends into the tangent line
        j, k = np.unravel_index(int(np.argmax(shape[:, inner])), shape[:, inner].shape)
        k += inner.start
        phi_k = devs[j + 1][0][k]
        r_mid = r_mm + 0.5 * (devs[0][1][k] + devs[j + 1][1][k])
        mid = c_mm + r_mid * np.array([np.cos(phi_k), np.sin(phi_k)])
        ins = ax.inset_axes([0.27, 0.27, 0.46, 0.46])
        for tr, p in zip(traces, planes):
            ins.plot(p[:, 0], p[:, 1], **_plot_kw(tr, marker_size=5.0))
        h = INSET_MM / 2
        ins.set_xlim(mid[0] - h, mid[0] + h)
        ins.set_ylim(mid[1] - h, mid[1] + h)
        ins.set_aspect("equal")
        ins.tick_params(labelsize=7)
        ins.set_title(f"magnified: {INSET_MM:g} mm × {INSET_MM:g} mm", fontsize=8, pad=2)
        _style(ins)
        ax.indicate_inset_zoom(ins, edgecolor="#555555")

    # --- (b) shape: radial distance from the centre − R (polar, exaggerated) ---
    lo = min(float(np.min(d)) for _, d in devs)
    hi = max(float(np.max(d)) for _, d in devs)
    step = _nice_step(hi - lo)
    lo_t = min(np.floor(lo / step) * step, -step)
    hi_t = max(np.ceil(hi / step) * step, step)
    for tr, (phi, d) in zip(traces, devs):
        pax.plot(phi, d, **_plot_kw(tr, marker_size=4.0))
    pax.set_rorigin(lo_t - 0.7 * (hi_t - lo_t))
    pax.set_ylim(lo_t, hi_t)
    ticks = np.arange(lo_t, hi_t + step / 2, step)
    pax.set_rticks(ticks)
    pax.set_yticklabels([])
    # ring labels on top of the curves, where the circle meets the straight line (0°)
    for i, val in enumerate(ticks):
        text = ("0" if abs(val) < 1e-9 else f"{val:+g}".replace("-", "−")) + (" mm" if i == len(ticks) - 1 else "")
        pax.text(0.0, val, text, ha="left" if i == len(ticks) - 1 else "center", va="center", fontsize=8,
                 zorder=10, bbox=dict(facecolor="white", edgecolor="none", alpha=0.85, pad=0.6))
    pax.set_thetagrids(np.arange(0, 360, 45), labels=[f"{a}°" if a else "" for a in range(0, 360, 45)],
                       fontsize=8)
    pax.set_title("(b) shape: distance from the centre − R, mm (+ outward),\n"
                  f"exaggerated; angle around the circle, 0° = +{geometry.axis_labels[0]}", fontsize=11)

    # --- (c), (d) deviation from the desired point at the same sample (what Table 1 counts) ---
    for tr in others:
        ang, rad, out = synchronous_deviation(tr.x[circ], ref_tr.x[circ], geometry)
        kw = _plot_kw(tr, marker_size=4.0)
        rax.plot(ang, rad, **kw)
        zax.plot(ang, out, **kw)
    up = "up" if geometry.axis_labels == ("x", "y") else "along the normal"
    for a, name in ((rax, "(c) radial error at the same time, mm (+ outward)"),
                    (zax, f"(d) out-of-plane error at the same time, mm (+ {up})")):
        a.axhline(0.0, color=COLORS["desired"], linewidth=1.4)
        a.set_title(name, fontsize=11)
        a.set_xlabel("angle of the desired point around the circle, deg")
        a.set_xticks(np.arange(0, 361, 45))
        _style(a)
    rax.set_ylabel("mm")
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=min(len(traces), 4), fontsize=10, frameon=False)
    return fig


def _nice_step(span: float) -> float:
    """A round tick step giving 3–6 ticks over ``span``."""
    if not np.isfinite(span) or span <= 0:
        return 0.5
    raw = span / 3
    mag = 10 ** np.floor(np.log10(raw))
    for mult in (1, 2, 2.5, 5, 10):
        if raw <= mult * mag:
            return float(mult * mag)
    return float(10 * mag)


def error_along_path_figure(t: np.ndarray, errors: dict[str, dict[str, np.ndarray]],
                            colors: dict[str, str], *, circle_s: tuple[float, float] | None,
                            title: str) -> Figure:
    """Path error normal to the motion against time, for several controllers.

    Parameters
    ----------
    t : (N,) ndarray
        Time, s.
    errors : dict
        Panel name (e.g. ``"desired − motor"``) → controller label → ``|e_p|`` (N,), mm.
    colors : dict
        Controller label → colour.
    circle_s : (float, float) or None
        Time interval of the small circle, shaded.
    title : str

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = Figure(figsize=(12.0, 2.7 + 2.3 * len(errors)), layout="constrained")
    axes = fig.subplots(len(errors), 1, sharex=True, squeeze=False)[:, 0]
    fig.suptitle(title, fontsize=13, fontweight="bold")
    for ax, (panel, curves) in zip(axes, errors.items()):
        if circle_s is not None:
            ax.axvspan(*circle_s, color="#f0e442", alpha=0.25, linewidth=0, label="small circle")
        for label, e in curves.items():
            ax.plot(t, e, color=colors[label], linewidth=1.3, label=label)
        ax.set_ylabel(f"|{panel}|, mm")
        ax.set_ylim(bottom=0)
        _style(ax)
        ax.legend(loc="upper right", fontsize=9, ncol=len(curves) + 1)
    axes[-1].set_xlabel("time, s")
    axes[-1].set_xlim(t[0], t[-1])
    return fig


def learning_figure(histories: dict[str, Sequence], colors: dict[str, str], *,
                    evaluated: dict[str, float], title: str) -> Figure:
    """Training error against learning iteration.

    Parameters
    ----------
    histories : dict
        Controller label → sequence of :class:`flexpath.training.driver.IterationInfo`.
    colors : dict
        Controller label → colour.
    evaluated : dict
        Controller label → desired − arm rms (mm) of the trained controller,
        evaluated on a fresh twin (drawn as a dashed level).
    title : str

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = Figure(figsize=(12.0, 4.6), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    fig.suptitle(title, fontsize=13, fontweight="bold")
    last_it = 0
    for label, hist in histories.items():
        its = np.array([h.iteration for h in hist])
        rms = np.array([h.error_rms_mm for h in hist])
        tracker = np.array([h.tracker_runs for h in hist])
        new_meas = np.diff(np.concatenate([[0], tracker])) > 0
        col = colors[label]
        ax.plot(its, rms, color=col, marker="o", linewidth=1.6, label=f"{label}: error seen by training")
        if new_meas.any():
            ax.plot(its[new_meas], rms[new_meas], linestyle="none", marker="D", markersize=10,
                    markerfacecolor="none", markeredgecolor=col, markeredgewidth=1.5)
        if label in evaluated:
            ax.axhline(evaluated[label], color=col, linestyle="--", linewidth=1.2,
                       label=f"{label}: desired − arm rms, fresh twin")
        last_it = max(last_it, int(its.max()))
    ax.plot([], [], linestyle="none", marker="D", markersize=9, markerfacecolor="none", markeredgecolor="#444444",
            label="iteration with a new tracker measurement")
    ax.set_xlabel("learning iteration (0 = standard controller)")
    ax.set_ylabel("rms path error normal to the motion, mm")
    ax.set_xticks(np.arange(0, last_it + 1))
    ax.set_ylim(bottom=0)
    _style(ax)
    ax.legend(loc="upper right", fontsize=9, ncol=2)
    return fig


def paths_figure(paths: Sequence, *, circle: CircleGeometry | None = None, title: str) -> Figure:
    """The desired paths (analog of the paper's Figure 3), coloured by TCP speed.

    Parameters
    ----------
    paths : sequence of flexpath.paths.Path
        The first is drawn from above (x up, y to the left: a true top view
        with the robot base below), the others in 3-D.
    circle : CircleGeometry, optional
        The small circle of the first path, marked.
    title : str

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = Figure(figsize=(12.0, 4.6), layout="constrained")
    fig.suptitle(title, fontsize=13, fontweight="bold")
    gs = fig.add_gridspec(1, len(paths), width_ratios=[1.5] + [1.0] * (len(paths) - 1))
    speeds = [p.tcp_speed() for p in paths]
    vmax = max(float(s.max()) for s in speeds)
    sc = None
    for i, (p, s) in enumerate(zip(paths, speeds)):
        x = p.x * M_TO_MM
        if i == 0:
            ax = fig.add_subplot(gs[0, 0])
            sc = ax.scatter(x[:, 1], x[:, 0], c=s, s=6, cmap="viridis", vmin=0, vmax=vmax)
            ax.plot(x[0, 1], x[0, 0], marker="s", color="k", markersize=7, linestyle="none", label="start / end")
            if circle is not None:
                c = circle.center * M_TO_MM
                r = circle.radius * M_TO_MM
                a = np.linspace(0, 2 * np.pi, 100)
                ax.plot(c[1] + 1.6 * r * np.sin(a), c[0] + 1.6 * r * np.cos(a), color="#D55E00", linewidth=1.2,
                        linestyle="--", label=f"small circle (d = {2 * r:.0f} mm), zoomed in Fig. 7–9")
            ax.set_aspect("equal")
            ax.invert_xaxis()  # y to the left: seen from above, z towards the viewer
            ax.set_xlabel("y, mm")
            ax.set_ylabel("x, mm")
            ax.set_title(f"{p.name}: seen from above (z = {np.median(x[:, 2]):.0f} mm)", fontsize=11)
            ax.legend(loc="upper center", fontsize=9, bbox_to_anchor=(0.5, -0.2), ncol=2, frameon=False)
            _style(ax)
        else:
            ax = fig.add_subplot(gs[0, i], projection="3d")
            ax.scatter(x[:, 0], x[:, 1], x[:, 2], c=s, s=5, cmap="viridis", vmin=0, vmax=vmax)
            ax.set_xlabel("x, mm", fontsize=9)
            ax.set_ylabel("y, mm", fontsize=9)
            ax.set_zlabel("z, mm", fontsize=9)
            ax.tick_params(labelsize=7)
            span = np.ptp(x, axis=0).max() / 2
            mid = 0.5 * (x.max(axis=0) + x.min(axis=0))
            ax.set_xlim(mid[0] - span, mid[0] + span)
            ax.set_ylim(mid[1] - span, mid[1] + span)
            ax.set_zlim(mid[2] - span, mid[2] + span)
            ax.set_title(f"{p.name}", fontsize=11)
    if sc is not None:
        fig.colorbar(sc, ax=fig.axes, label="TCP speed, m/s", shrink=0.8)
    return fig

#: Figure files: name -> what it shows.
FIGURES: dict[str, str] = {
    "figure3.png": "the desired paths",
    "figure7.png": "standard controller on the small circle: internal vs external measurement",
    "figure8.png": "small circle, arm side: standard, universal, explicitly learned",
    "figure9.png": "another robot: standard vs the first robot's controller",
    "error_along_path.png": "path error normal to the motion against time",
    "learning.png": "training error against learning iteration",
}
