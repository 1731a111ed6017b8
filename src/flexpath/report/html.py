"""The demo's report: one self-contained HTML page.

:func:`render_report` turns a :class:`flexpath.studies.demo.DemoResult` and
the figures' PNG bytes into a page with inline CSS and the images embedded as
``data:image/png;base64`` URIs — no scripts, no fonts, no links to anything
outside the file, so it can be mailed or archived as it is.

Every statement about results in the text is computed from the numbers of
the result (a sentence changes its wording when the twin disagrees with the
paper); nothing is claimed that the figures do not show.
"""

from __future__ import annotations

import base64
import html
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

from flexpath.report.figures import FIGURES
from flexpath.report.table1 import CASES, HEADLINES, QUANTITIES, QUANTITY_LABELS

if TYPE_CHECKING:  # pragma: no cover - typing only
    from flexpath.report.table1 import DemoResult

__all__ = ["render_report", "percent", "percent_range", "data_uri"]

_CSS = """
:root { --fg: #1d232b; --muted: #5c6773; --line: #d7dce1; --accent: #00695c; --paper: #7a5b00; }
* { box-sizing: border-box; }
body { margin: 0; background: #f5f6f7; color: var(--fg);
       font: 16px/1.55 system-ui, -apple-system, "Segoe UI", "DejaVu Sans", Roboto, sans-serif; }
main { max-width: 1180px; margin: 0 auto; padding: 28px 36px 48px; background: #fff; }
h1 { font-size: 30px; line-height: 1.2; margin: 4px 0 6px; }
h2 { font-size: 22px; margin: 38px 0 10px; padding-bottom: 4px; border-bottom: 2px solid var(--line); }
h3 { font-size: 18px; margin: 22px 0 6px; }
p { margin: 8px 0; }
.sub { color: var(--muted); margin: 0 0 18px; }
.warn { background: #fff4d6; border: 1px solid #e8c66a; padding: 10px 14px; border-radius: 6px; }
.cards { display: flex; gap: 14px; margin: 18px 0 8px; flex-wrap: wrap; }
.card { flex: 1 1 250px; border: 1px solid var(--line); border-radius: 8px; padding: 12px 16px; background: #fafbfb; }
.card .big { font-size: 34px; font-weight: 700; color: var(--accent); line-height: 1.1; }
.card .paper { color: var(--paper); font-weight: 600; }
.card .what { color: var(--muted); font-size: 14px; }
table { border-collapse: collapse; width: 100%; margin: 10px 0; font-variant-numeric: tabular-nums; }
th, td { border-bottom: 1px solid var(--line); padding: 6px 8px; vertical-align: top; }
th { text-align: left; background: #eef1f3; font-size: 14px; }
td.num, th.num { text-align: right; white-space: nowrap; }
td .p { display: block; color: var(--paper); font-size: 13px; }
td .s { display: block; color: var(--muted); font-size: 12px; font-weight: 400; }
td code { white-space: nowrap; }
tr.group td { background: #f4f6f7; font-weight: 700; padding-top: 10px; }
tr.headline td:first-child { border-left: 4px solid var(--accent); }
td.better { color: var(--accent); font-weight: 600; }
td.worse { color: #b3261e; font-weight: 600; }
table.kv td:first-child { color: var(--muted); width: 260px; }
figure { margin: 22px 0 30px; }
figure img { width: 100%; height: auto; border: 1px solid var(--line); border-radius: 4px; }
figcaption { margin-top: 8px; font-size: 15px; }
figcaption b { color: var(--fg); }
.eq { background: #f4f6f7; border-left: 3px solid var(--line); padding: 6px 12px; margin: 8px 0;
      font-family: "DejaVu Sans Mono", Menlo, Consolas, monospace; font-size: 14px; white-space: pre-wrap; }
ol.method > li { margin-bottom: 10px; }
code { font-family: "DejaVu Sans Mono", Menlo, Consolas, monospace; font-size: 14px; background: #f0f2f4;
       padding: 0 3px; border-radius: 3px; }
.legend { color: var(--muted); font-size: 14px; }
footer { color: var(--muted); font-size: 14px; margin-top: 36px; border-top: 1px solid var(--line); padding-top: 10px; }
"""


def percent(reduction: float) -> str:
    """A reduction as the paper writes it: 0.68 → ``"−68 %"``, −0.1 → ``"+10 %"``."""
    if not np.isfinite(reduction):
        return "n/a"
    v = -100.0 * reduction
    sign = "−" if v < -0.5 else "+" if v > 0.5 else "±"
    return f"{sign}{abs(v):.0f} %"


def percent_range(lo: float, hi: float) -> str:
    """A range of reductions: (0.55, 0.70) → ``"−55 … −70 %"``."""
    a, b = percent(min(lo, hi)), percent(max(lo, hi))
    return f"{a[:-2]} … {b}"


def _ms(v: float) -> str:
    """Milliseconds without a negative zero."""
    return f"{round(v) + 0.0:.0f}"


def data_uri(png: bytes) -> str:
    """``data:image/png;base64,…`` of PNG bytes."""
    if not png.startswith(b"\x89PNG\r\n\x1a\n"):
        raise ValueError("data_uri expects PNG bytes (they do not start with the PNG signature)")
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _mm(v: float, nd: int = 3) -> str:
    return f"{v:.{nd}f}"


def _limit_text(limit: Any) -> str:
    """A correction limit of the settings (one number, or one per joint) as text, deg."""
    if isinstance(limit, (list, tuple)):
        return " / ".join(f"{v:.2g}°" for v in limit) + " (A1 … A6)"
    return f"{limit:g}°"


def _e(s: Any) -> str:
    return html.escape(str(s), quote=True)


def _change(a: float, b: float) -> str:
    """``"0.808 → 0.298 mm (−63 %)"``."""
    return f"{_mm(a)} → {_mm(b)} mm ({percent(1.0 - b / a)})"


def _size(shape_mm: float) -> str:
    """Shape deviation as words: 'X mm too small/large'."""
    if abs(shape_mm) < 0.05:
        return "the right size (within 0.05 mm)"
    return f"{abs(shape_mm):.2f} mm too {'large' if shape_mm > 0 else 'small'}"


# ---------------------------------------------------------------------------
# text from numbers
# ---------------------------------------------------------------------------


def _summary(res: "DemoResult") -> str:
    cards = []
    what = {
        "reference-explicit": "real path error (desired − arm rms) on the trained reference path",
        "circles-learned-on-reference": "on the other path (circles), controller trained on the reference path",
        "other-robot-learned-on-first-robot": "on another robot of the same type, controller of the first robot",
    }
    for case, pct in HEADLINES.items():
        r = res.reduction(case)
        cards.append(
            f'<div class="card"><div class="big">{percent(r)}</div>'
            f'<div class="paper">paper: −{pct} %</div><div class="what">{_e(what[case])}</div></div>')
    u, x, s = (res.row(c) for c in ("reference-universal", "reference-explicit", "reference-standard"))
    wins_dm = u.desired_motor.rms_mm < x.desired_motor.rms_mm
    loses_da = u.desired_arm.rms_mm > x.desired_arm.rms_mm
    if wins_dm and loses_da:
        pattern = ("As in the paper, the universal controller (trained on encoders only) wins on desired − motor "
                   f"({_mm(u.desired_motor.rms_mm)} vs {_mm(x.desired_motor.rms_mm)} mm rms) but loses on the real "
                   f"error desired − arm ({_mm(u.desired_arm.rms_mm)} vs {_mm(x.desired_arm.rms_mm)} mm): the encoders "
                   "do not see the gears' deflection.")
    else:
        pattern = ("Unlike the paper, the universal controller does not show the pattern 'wins on desired − motor, "
                   f"loses on desired − arm': desired − motor {_mm(u.desired_motor.rms_mm)} vs "
                   f"{_mm(x.desired_motor.rms_mm)} mm, desired − arm {_mm(u.desired_arm.rms_mm)} vs "
                   f"{_mm(x.desired_arm.rms_mm)} mm (universal vs explicitly learned).")
    learned = [c for c in CASES if c.baseline]
    better = [c for c in learned if res.row(c.case).desired_arm.rms_mm < res.row(c.baseline).desired_arm.rms_mm]
    if len(better) == len(learned):
        verdict = f"All {len(learned)} learned rows reduce the real path error against the standard controller of their block."
    else:
        worse = ", ".join(c.case for c in learned if c not in better)
        verdict = (f"{len(better)} of the {len(learned)} learned rows reduce the real path error against the standard "
                   f"controller of their block; not: {worse}.")
    spread = res.observations.get("spread")
    if spread:
        rngs = ", ".join(f"{percent_range(spread[c]['desired_arm_reduction']['min'], spread[c]['desired_arm_reduction']['max'])}"
                         for c in HEADLINES)
        verdict += (f" Repeating training and evaluation with {len(res.observations['seeds_run'])} seeds, the three "
                    f"headline reductions range over {rngs}.")
    return (
        '<div class="cards">' + "".join(cards) + "</div>"
        f"<p>{verdict} On the reference path the standard "
        f"controller's desired − arm error is {_mm(s.desired_arm.rms_mm)} mm rms (paper "
        f"{_mm(res.row('reference-standard', paper=True).desired_arm.rms_mm)}). "
        f"{pattern}</p>"
    )


_METHOD = """
<p>An industrial robot is commanded through its positional interface: every cycle (T = {cycle_ms:g} ms) the user
sends joint commands <i>q<sub>c</sub></i> and reads back the motor-side joint angles <i>q</i> from the encoders. The
robot's own cascaded controller (position → velocity → current loop) stays untouched. At full speed the tool centre
point (TCP) leaves the desired path for two reasons: the servo loops lag (seen by the encoders:
<b>desired − motor</b>) and the gears deflect (not seen by the encoders: <b>motor − arm</b>). The sum,
<b>desired − arm</b>, is the real path error. The method learns a feedforward controller in three levels:</p>
<ol class="method">
<li><b>Level 1 — a coarse joint model (Eq. 1).</b> For every joint a linear, decoupled, time-discrete
impulse-response model predicts the next measured motor angle from the commands of the last n<sub>s</sub> = 10
cycles, relative to a moving point of linearisation. Its coefficients are estimated by a recursive Kalman filter;
small random excitation added to the commands makes the estimate converge.</li>
<li><b>Level 2 — optimal commands for the training path (Eq. 2–3).</b> The cartesian error is the desired minus the
measured joint angles mapped through the TCP Jacobian and reduced by a selection Φ to the components that matter
(Eq. 2). Inserting the model of Level 1 gives one large linear system between the command corrections and the error
(Eq. 3). Instead of solving it exactly, the corrections are <i>estimated</i> (the paper's inverse Kalman filter; in
flexpath the equivalent regularised least squares whose normal equations are block-banded and solved by banded
Cholesky), at a cost proportional to the path length N.</li>
<li><b>Level 3 — a feedforward controller that generalises (Eq. 4).</b> The command is the desired angle plus a
weighted sum of the differences between the next n<sub>d</sub> = 15 desired angles (180 ms preview) and the current
one; the weights r(i, j) are fitted to the optimal commands of Level 2. It sees only the desired path, never the
error, so it also serves paths it was not trained on. Levels 2 and 3 repeat: run the robot with the controller,
re-identify, optimise, fit.</li>
<li><b>Elasticity (Eq. 5–7).</b> The encoders cannot see the gears' deflection; an external device measures the TCP.
Its clock differs from the robot's (at 1 m/s, 1 ms of skew is 1 mm), so the error is expressed in a time-variant
coordinate system of motion T<sub>p</sub> (Eq. 5) and only the two components normal to the direction of motion are
used (Eq. 6: e<sub>p</sub> = T<sub>p</sub>(x<sub>d</sub> − x<sub>a</sub>)). Measurements are costly, so the
deformation Δx = x<sub>a</sub> − x (arm minus encoder TCP, Eq. 7) is measured once and added to the encoder TCP in
the following iterations; a final measurement with the adapted controller checks that x + Δx still represents the
arm. <b>Universal</b> controller = trained with the encoders only; <b>explicitly learned</b> = trained with the
external measurements.</li>
<li><b>Beyond the paper.</b> Eq. 4 acts on the desired angles plus the deflection of the gears under the torques
of the desired motion, K<sup>−1</sup>(M(q) q̈ + C(q, q̇) q̇), from the nominal robot type's rigid-body dynamics and
the robot file's gear stiffness: the motors run ahead of the arm by what the gears will give, in any configuration.
A coarse model of the robot's own servo cascade (position loop, velocity loop with integral action, the load of the
nominal rigid-body model on the motor, friction) is identified from the first excited run by least squares, and Eq. 4
acts on its inverse along that motor motion: the servo loops are answered with the load and configuration of every
new path, and the learned weights are left with what the model misses. Level 3 is refined directly on the error
Level 2 predicts normal to the motion.
A compliance model identified from the measured run carries Δx to each later encoder-only run, and only the
first run carries excitation, so later errors are not blurred by what the model mispredicts of it.
The explicitly learned controller also carries a <b>static compensation</b>: the gear sag under gravity and the joint
zero offsets that the calibration poses show (κ<sub>j</sub> g<sub>j</sub>(q) + o<sub>j</sub>, fitted to their residuals),
which Eq. 4 — a combination of the coming changes of q<sub>d</sub> — cannot express.</li>
</ol>
<p>Table 1 reports, for each case, the rms and the maximum of the length of the 2-DOF difference normal to the desired
motion (Eq. 6) for the three pairs of signals. Here they are computed sample by sample over the motion (plus 0.25 s
on both sides), with "arm" the twin's true arm-side TCP in the robot frame a calibration gives.</p>
"""


def _table(res: "DemoResult") -> str:
    head = ('<tr><th rowspan="2">case</th>'
            + "".join(f'<th class="num" colspan="2">{_e(QUANTITY_LABELS[q])}, mm</th>' for q in QUANTITIES)
            + '<th class="num" rowspan="2">desired − arm rms<br>vs standard</th></tr>'
            + "<tr>" + '<th class="num">rms</th><th class="num">max</th>' * len(QUANTITIES) + "</tr>")
    body = []
    group = None
    for c in CASES:
        tw, pa = res.row(c.case), res.row(c.case, paper=True)
        if c.group != group:
            group = c.group
            where = {"reference path": f"reference path, {tw.robot}",
                     "other path": f"other path: {tw.path}, {tw.robot}",
                     "other robot": f"other robot: {tw.robot}, {tw.path} path"}[group]
            body.append(f'<tr class="group"><td colspan="8">{_e(where)}</td></tr>')
        cells = []
        for q in QUANTITIES:
            for stat in ("rms_mm", "max_mm"):
                cells.append(f'<td class="num">{_mm(getattr(tw.stats(q), stat))}'
                             f'<span class="p">{_mm(getattr(pa.stats(q), stat))}</span></td>')
        if c.baseline is None:
            red = '<td class="num"></td>'
        else:
            r = res.reduction(c.case)
            cls = "better" if r > 0 else "worse"
            spread = (res.observations.get("spread") or {}).get(c.case, {}).get("desired_arm_reduction")
            rng = (f'<span class="s">{len(res.observations["seeds_run"])} seeds: '
                   f'{percent_range(spread["min"], spread["max"])}</span>' if spread else "")
            red = (f'<td class="num {cls}">{percent(r)}'
                   f'<span class="p">{percent(res.reduction(c.case, paper=True))}</span>{rng}</td>')
        cls = ' class="headline"' if c.case in HEADLINES else ""
        body.append(f'<tr{cls}><td>{_e(c.label)}<span class="p">paper</span></td>{"".join(cells)}{red}</tr>')
    return (f"<table>{head}{''.join(body)}</table>"
            '<p class="legend">Each cell: the twin (black) above the paper\'s Table 1 (brown). '
            "Rows marked at the left are the reductions the paper's text quotes (−68 %, −69 %, −48 %)."
            + (f" Grey: the range of the reduction over {len(res.observations['seeds_run'])} seeds "
               f"({', '.join(map(str, res.observations['seeds_run']))}; training and evaluation repeated), "
               "the rows themselves are those of the first seed." if res.observations.get("spread") else "")
            + "</p>")


def _captions(res: "DemoResult") -> dict[str, str]:
    obs = res.observations
    circ = obs["circle"]
    runs = obs["circle_runs"]
    d_mm = circ["diameter_mm"]
    r_m = d_mm / 2000.0
    v = circ["speed_m_s"]
    row = res.row
    s, u, x = row("reference-standard"), row("reference-universal"), row("reference-explicit")

    def sagitta(lag_ms: float) -> float:
        # radial error at the same time of a point trailing by lag on the circle: −R (1 − cos(v τ / R))
        return -r_m * (1 - np.cos(v * lag_ms / 1e3 / r_m)) * 1e3

    sm, sa = runs["standard.motor"], runs["standard.arm"]
    cap7 = (
        f"<b>Standard controller on the {d_mm:.0f} mm circle of the reference path</b> (evaluation run, kr6, "
        f"{v:.2f} m/s). Solid: desired path; dotted: TCP computed from the encoders (internal measurement); "
        f"dashed: the arm's TCP (what an external device measures). "
        f"(b) In shape, the encoder TCP runs the circle {_size(sm['shape_mean_mm'])} on average and the arm "
        f"{_size(sa['shape_mean_mm'])}; internal and external measurement disagree by "
        f"{abs(sm['shape_mean_mm'] - sa['shape_mean_mm']):.2f} mm — the gears deflect "
        f"(motor − arm up to {_mm(s.motor_arm.max_mm)} mm over the path). "
        f"(c) At the same instant the arm is on average {abs(sa['radial_mean_mm']):.2f} mm "
        f"{'inside' if sa['radial_mean_mm'] < 0 else 'outside'} the desired point: it trails the desired TCP by "
        f"{_ms(sa['lag_ms'])} ms (encoders: {_ms(sm['lag_ms'])} ms), and on a circle this small a lag alone puts the "
        f"trailing point {abs(sagitta(sa['lag_ms'])):.2f} mm inside (the chord's sagitta). That time-synchronous "
        f"error normal to the motion, (c) and (d) together, is what Table 1 counts; panel (b) shows the shape only."
    )
    ua, xa = runs["universal.arm"], runs["explicit.arm"]
    best_dm = min((s, u, x), key=lambda r_: r_.desired_motor.rms_mm)
    cap8 = (
        "<b>The arm side on the small circle with the three controllers</b> (evaluation run on a fresh twin). "
        f"<b>Universal</b> (encoders only): desired − motor {_change(s.desired_motor.rms_mm, u.desired_motor.rms_mm)}"
        f"{', the best of the three' if best_dm is u else ''}, but desired − arm only "
        f"{_change(s.desired_arm.rms_mm, u.desired_arm.rms_mm)} (paper {percent(res.reduction('reference-universal', paper=True))}); "
        f"it runs the circle {_size(ua['shape_mean_mm'])} in shape (standard arm: {_size(sa['shape_mean_mm'])}). "
        f"<b>Explicitly learned</b> (tracker): desired − arm {_change(s.desired_arm.rms_mm, x.desired_arm.rms_mm)} "
        f"(paper −{HEADLINES['reference-explicit']} %); the lag on the circle falls from {_ms(sa['lag_ms'])} ms to "
        f"{_ms(xa['lag_ms'])} ms, and the shape is {_size(xa['shape_mean_mm'])}. "
        f"Out of the plane (d) the rms is {sa['out_of_plane_rms_mm']:.2f} / {ua['out_of_plane_rms_mm']:.2f} / "
        f"{xa['out_of_plane_rms_mm']:.2f} mm (standard / universal / explicit)."
    )
    vs, ve = row("other-robot-standard"), row("other-robot-learned-on-first-robot")
    vsa, vea = runs["other-robot standard.arm"], runs["other-robot explicit.arm"]
    cap9 = (
        f"<b>Another robot of the same type</b> ({_e(vs.robot)}: gear stiffness, damping, friction, motor inertia, "
        "link lengths and encoder zero offsets drawn within the tolerances of the kr6 parameter file), running the "
        "controller learned on the first robot without retraining. desired − arm "
        f"{_change(vs.desired_arm.rms_mm, ve.desired_arm.rms_mm)} rms (paper −{HEADLINES['other-robot-learned-on-first-robot']} %), "
        f"max {_mm(vs.desired_arm.max_mm)} → {_mm(ve.desired_arm.max_mm)} mm. "
        f"The same controller reached {_mm(x.desired_arm.rms_mm)} mm on the robot it was trained on"
        f"{'' if ve.desired_arm.rms_mm <= x.desired_arm.rms_mm else f'; the difference, {ve.desired_arm.rms_mm - x.desired_arm.rms_mm:.3f} mm, is the price of the other robot’s scatter (the paper: the differences between the two robots show the reachable accuracy without measurements of the robot used)'}. "
        f"Lag on the circle: {_ms(vsa['lag_ms'])} → {_ms(vea['lag_ms'])} ms; shape: {_size(vsa['shape_mean_mm'])} → "
        f"{_size(vea['shape_mean_mm'])}."
    )
    sh = obs["error_share"]["standard"]
    share_txt = (
        f"<b>The path error normal to the motion along the whole reference path</b>, evaluation runs on kr6; the "
        f"shaded interval is the small circle. With the standard controller the circle takes "
        f"{100 * sh['circle_time_share']:.0f} % of the motion time but carries {100 * sh['circle_error_share']:.0f} % "
        f"of the squared desired − arm error; its largest error, {_mm(sh['max_error_mm'])} mm at t = "
        f"{sh['max_error_t_s']:.2f} s, lies {'inside' if sh['max_error_in_circle'] else 'outside'} the circle. "
        f"With the explicitly learned controller the circle carries "
        f"{100 * obs['error_share']['explicit']['circle_error_share']:.0f} % of a smaller total "
        f"(largest error {_mm(obs['error_share']['explicit']['max_error_mm'])} mm)."
    )
    tr = res.settings["training"]
    parts = []
    for name, label in (("universal", "universal"), ("explicit", "explicitly learned"),
                        ("explicit-circles", "explicitly learned for circles")):
        t = tr[name]
        h = t["history"]
        best = min(h, key=lambda i: i["error_rms_mm"])
        parts.append(
            f"{label} ({t['path']}, {t['mode']}): {_mm(h[0]['error_rms_mm'])} → {_mm(best['error_rms_mm'])} mm "
            f"(best, iteration {best['iteration']} of {t['iterations']}), {t['encoder_runs']} encoder and "
            f"{t['tracker_runs']} tracker runs")
    u_best = min(h_["error_rms_mm"] for h_ in tr["universal"]["history"])
    gap = (f" For the universal controller the real error ({_mm(u.desired_arm.rms_mm)} mm) stays above what its "
           f"training saw ({_mm(u_best)} mm): the encoders cannot see the gears' deflection."
           if u.desired_arm.rms_mm > u_best else "")
    cap_learn = (
        "<b>Error against learning iteration.</b> Solid: the rms error the training itself sees — in internal mode "
        "the encoder error (desired − motor, normal to the motion), in external mode the estimated arm error "
        "(encoders + Δx of Eq. 7). Iteration 0 runs the standard controller; diamonds mark iterations with a new "
        "tracker measurement (after the tracker's calibration). Dashed: the desired − arm rms of each trained "
        "controller on a fresh twin (Table 1). " + "; ".join(parts) + "." + gap +
        " The paper trains with two measured trajectories after calibration."
    )
    cap3 = (
        f"<b>The desired paths</b> (analog of the paper's Figure 3), planned at full speed for the kr6 twin. "
        f"Left: the horizontal reference path ({res.settings['paths']['reference']['length_m']:.2f} m in "
        f"{res.settings['paths']['reference']['duration_s']:.2f} s, up to "
        f"{res.settings['paths']['reference']['max_speed_m_s']:.2f} m/s) with its {d_mm:.0f} mm circle; right: the "
        f"other path, horizontal and vertical 0.4 m circles "
        f"({res.settings['paths']['circles']['length_m']:.2f} m, up to "
        f"{res.settings['paths']['circles']['max_speed_m_s']:.2f} m/s)."
    )
    return {"figure3.png": cap3, "figure7.png": cap7, "figure8.png": cap8, "figure9.png": cap9,
            "error_along_path.png": share_txt, "learning.png": cap_learn}


def _settings(res: "DemoResult") -> str:
    st = res.settings
    seeds = st["seeds"]
    sec = st.get("seconds", {})
    kv = [
        ("flexpath version", st["flexpath_version"]),
        ("command cycle", f"{1e3 * st['cycle_s']:g} ms"),
        ("robot", f"{st['robot']} (KR6-class digital twin); other robot: {st['other_robot']} (variant seed "
                  f"{st['variant_seed']}, fixed in advance)"),
        ("seed", f"{st['seed']}: training twins seeded {seeds['universal']} (universal), {seeds['explicit']} "
                 f"(explicit), {seeds['explicit-circles']} (explicit for circles); every evaluation on a fresh twin "
                 f"seeded {seeds['evaluation']}"),
        ("training", f"at most {st['max_iterations']} iterations per controller"
                     f"{' (quick run)' if st['quick'] else ''}; n_s = {st['train_settings']['n_s']}, "
                     f"n_d = {st['train_settings']['n_d']}; commands within ±{_limit_text(st['correction_limit_deg'])} of q_d"),
        ("repetitions", f"{st['repeats']} more seed(s): {', '.join(map(str, res.observations['seeds_run'][1:]))} "
                        "(training and evaluation, for the spread)" if st["repeats"] else "none"),
        ("run time", ", ".join(f"{k} {v:.1f} s" for k, v in sec.items())),
        ("Python / numpy", f"{st['python']} / {st['numpy']}"),
    ]
    rows = "".join(f"<tr><td>{_e(k)}</td><td>{_e(v)}</td></tr>" for k, v in kv)
    tr_rows = []
    for name, t in st["training"].items():
        msgs = "; ".join(t["messages"])
        status = "converged" if t["converged"] else "" if msgs else "stopped"
        tr_rows.append(
            f"<tr><td><code>controller-{_e(name)}.json</code></td><td>{_e(t['path'])}</td><td>{_e(t['mode'])}</td>"
            f'<td class="num">{t["iterations"]}</td><td class="num">{t["encoder_runs"]}</td>'
            f'<td class="num">{t["tracker_runs"]}</td><td>{_e("; ".join(x for x in (status, msgs) if x))}</td></tr>')
    reproduce = (f"flexpath evaluate --controller controller-explicit.json --robot kr6 --path reference "
                 f"--seed {seeds['evaluation']}")
    return (
        f'<table class="kv">{rows}</table>'
        "<h3>Training</h3><table><tr><th>controller</th><th>path</th><th>mode</th><th class=\"num\">iterations</th>"
        "<th class=\"num\">encoder runs</th><th class=\"num\">tracker runs</th><th>how it ended</th></tr>"
        + "".join(tr_rows) + "</table>"
        f"<p>Each row of the table can be reproduced from the files in this directory, e.g. "
        f"<code>{_e(reproduce)}</code> prints the standard and the explicitly learned reference rows.</p>"
    )


def _caveats(res: "DemoResult") -> str:
    s, p = res.row("reference-standard"), res.row("reference-standard", paper=True)
    return (
        "<ul>"
        "<li>The twin is a KR6-class model built from public facts (KR 6/2 kinematics, a plausible mass split, "
        "elastic gears, a KRC-like cascaded controller), not a KR6/1; its figures are not the paper's robot's. "
        f"The twin's standard controller was tuned towards the paper's standard rows; in this run its "
        f"desired − arm error is {_mm(s.desired_arm.rms_mm)} mm rms (paper {_mm(p.desired_arm.rms_mm)}) with peaks of "
        f"{_mm(s.desired_arm.max_mm)} mm (paper {_mm(p.desired_arm.max_mm)}).</li>"
        "<li>The evaluation uses the twin's true arm TCP; the training in external mode uses the simulated tracker "
        "(noise, dropouts, its own clock and frame, calibrated over static poses) like on a real cell.</li>"
        + ("<li>Every evaluation runs on a fresh twin (other run-to-run scatter than in training), once per case "
           "and seed; the spread over seeds is in the table's last column.</li>" if res.observations.get("spread") else
           "<li>Every evaluation runs on a fresh twin (other run-to-run scatter than in training), once per case; "
           "no repetitions with other seeds in this run (see <code>--repeats</code>).</li>") +
        "</ul>"
    )


def render_report(result: "DemoResult", images: Mapping[str, bytes]) -> str:
    """The report page of a demo run.

    Parameters
    ----------
    result : DemoResult
        Rows, paper rows, settings and observations of the run.
    images : mapping
        Figure file name (``figure7.png`` …) → PNG bytes; embedded in the page.

    Returns
    -------
    str
        A complete HTML5 document; its only references are ``data:`` URIs.
    """
    caps = _captions(result)
    st = result.settings
    quick = ('<p class="warn"><b>Quick run</b> (smoke test): training stopped after '
             f"{st['max_iterations']} iterations; the figures are not the full demo's.</p>" if st["quick"] else "")
    figs = []
    for i, (name, what) in enumerate(FIGURES.items(), start=1):
        if name not in images:
            continue
        figs.append(f'<figure id="{_e(name[:-4])}"><img src="{data_uri(images[name])}" alt="{_e(what)}">'
                    f"<figcaption>{caps.get(name, _e(what))}</figcaption></figure>")
    files = ", ".join(f"<code>{_e(n)}</code>" for n in ("results.json", "report.html",
                                                          *(f"controller-{k}.json" for k in st["training"]),
                                                          *FIGURES))
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>flexpath demo — Table 1 and Figures 7–9 on the digital twin</title>
<style>{_CSS}</style>
</head>
<body>
<main>
<h1>Learning a controller for fast movements of an elastic robot — on the digital twin</h1>
<p class="sub">F. Lange &amp; G. Hirzinger, learning feedforward control of a robot with elastic joints (KUKA KR6/1), ICRA 1999:
Table 1 and Figures 7–9 reproduced by <code>flexpath demo</code> (flexpath {_e(st['flexpath_version'])},
seed {st['seed']}).</p>
{quick}
<h2>Result</h2>
{_summary(result)}
<h2>Table 1 — twin vs paper</h2>
<p>rms and maximum of the cartesian path differences at the TCP, normal to the motion, mm.</p>
{_table(result)}
<h2>Figures</h2>
{''.join(figs)}
<h2>The method</h2>
{_METHOD.format(cycle_ms=1e3 * st['cycle_s'])}
<h2>Settings</h2>
{_settings(result)}
<h2>What differs from the paper</h2>
{_caveats(result)}
<footer>Files in this directory: {files}. All numbers on this page are in <code>results.json</code>.</footer>
</main>
</body>
</html>
"""
