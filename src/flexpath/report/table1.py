"""Table 1 of Lange & Hirzinger (ICRA 1999) and the eight cases of the demo.

The paper reports, for eight cases, the rms and the maximum of the 2-DOF
cartesian path differences normal to the motion at the TCP, in mm, for three
pairs of signals:

* ``desired − motor`` — the dynamic lag the encoders see;
* ``motor − arm`` — the elastic deflection of the gears (invisible to the
  encoders);
* ``desired − arm`` — the real path error.

:data:`CASES` names the eight cases the demo reproduces on the twin (same
order as the paper); :data:`PAPER_TABLE1` holds the paper's figures for them
(transcribed from the table; the OCR's "5473" of the other robot's standard
row is 5.473 mm).  :data:`HEADLINES` are the three reductions of
``desired − arm`` rms the paper's text quotes (−68 %, −69 %, −48 %).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any

from flexpath.evaluate.metrics import ErrorStats

__all__ = ["QUANTITIES", "QUANTITY_LABELS", "Case", "CASES", "PAPER_TABLE1", "HEADLINES", "paper_reduction"]

#: The three path differences of Table 1, in the paper's order.
QUANTITIES: tuple[str, ...] = ("desired_motor", "motor_arm", "desired_arm")

#: Human-readable names of :data:`QUANTITIES`.
QUANTITY_LABELS: dict[str, str] = {
    "desired_motor": "desired − motor",
    "motor_arm": "motor − arm",
    "desired_arm": "desired − arm",
}


@dataclass(frozen=True)
class Case:
    """One row of Table 1.

    Attributes
    ----------
    case : str
        Short identifier, e.g. ``"reference-explicit"``.
    group : str
        The paper's block: ``"reference path"``, ``"other path"``, ``"other robot"``.
    label : str
        The row's text in the paper.
    controller : str
        ``"standard"``, ``"universal"`` (internal mode), ``"explicit"``
        (external mode, trained on the reference path) or
        ``"explicit-circles"`` (external mode, trained on the other path).
    baseline : str or None
        The ``case`` of the standard row this one is compared with (None for
        the standard rows themselves).
    """

    case: str
    group: str
    label: str
    controller: str
    baseline: str | None


#: The eight cases, in the paper's order.
CASES: tuple[Case, ...] = (
    Case("reference-standard", "reference path", "standard (cascaded) controller", "standard", None),
    Case("reference-universal", "reference path", "universal feedforward controller", "universal",
         "reference-standard"),
    Case("reference-explicit", "reference path", "explicitly learned controller", "explicit",
         "reference-standard"),
    Case("circles-standard", "other path", "standard (cascaded) controller", "standard", None),
    Case("circles-learned-on-reference", "other path", "explicitly learned controller (on the reference path)",
         "explicit", "circles-standard"),
    Case("circles-learned-for-circles", "other path", "explicitly learned controller for that path",
         "explicit-circles", "circles-standard"),
    Case("other-robot-standard", "other robot", "standard (cascaded) controller", "standard", None),
    Case("other-robot-learned-on-first-robot", "other robot", "explicitly learned controller (of the first robot)",
         "explicit", "other-robot-standard"),
)

#: Table 1 of the paper: case -> quantity -> (rms_mm, max_mm).
PAPER_TABLE1: dict[str, dict[str, tuple[float, float]]] = {
    "reference-standard": {"desired_motor": (0.766, 5.450), "motor_arm": (0.261, 1.509),
                           "desired_arm": (0.626, 5.075)},
    "reference-universal": {"desired_motor": (0.200, 1.269), "motor_arm": (0.342, 2.290),
                            "desired_arm": (0.459, 3.225)},
    "reference-explicit": {"desired_motor": (0.312, 1.725), "motor_arm": (0.303, 1.932),
                           "desired_arm": (0.202, 0.853)},
    "circles-standard": {"desired_motor": (1.834, 2.431), "motor_arm": (0.599, 1.223),
                         "desired_arm": (1.325, 2.200)},
    "circles-learned-on-reference": {"desired_motor": (0.599, 1.227), "motor_arm": (0.615, 1.289),
                                     "desired_arm": (0.411, 1.284)},
    "circles-learned-for-circles": {"desired_motor": (0.514, 1.043), "motor_arm": (0.617, 1.297),
                                    "desired_arm": (0.336, 1.097)},
    "other-robot-standard": {"desired_motor": (0.768, 5.473), "motor_arm": (0.372, 1.866),
                             "desired_arm": (0.584, 4.891)},
    "other-robot-learned-on-first-robot": {"desired_motor": (0.309, 1.709), "motor_arm": (0.457, 2.334),
                                           "desired_arm": (0.306, 1.665)},
}

#: The reductions of desired − arm rms the paper's text quotes: case -> rounded percent.
HEADLINES: dict[str, int] = {
    "reference-explicit": 68,
    "circles-learned-on-reference": 69,
    "other-robot-learned-on-first-robot": 48,
}


def paper_reduction(case: str, *, quantity: str = "desired_arm") -> float:
    """Relative reduction ``1 − rms(case) / rms(baseline)`` of the paper's Table 1.

    Parameters
    ----------
    case : str
        A learned case of :data:`CASES`.
    quantity : str
        One of :data:`QUANTITIES`.

    Returns
    -------
    float
        E.g. 0.677 for ``"reference-explicit"`` (the paper's −68 %).
    """
    by_case = {c.case: c for c in CASES}
    if case not in by_case or by_case[case].baseline is None:
        learned = [c.case for c in CASES if c.baseline]
        raise ValueError(f"case {case!r} has no standard row to compare with; use one of {', '.join(learned)}")
    base = by_case[case].baseline
    return 1.0 - PAPER_TABLE1[case][quantity][0] / PAPER_TABLE1[base][quantity][0]


@dataclass(frozen=True)
class DemoRow:
    """One row of Table 1: rms / max of the three path differences, mm.

    Attributes
    ----------
    case : str
        Identifier from :data:`flexpath.report.table1.CASES`.
    group, label : str
        The paper's block and row text.
    path, robot : str
        Path and robot it ran on (twin specs, or the paper's names).
    controller : str
        ``standard``, ``universal``, ``explicit`` or ``explicit-circles``.
    controller_file : str or None
        The controller's file in the output directory.
    desired_motor, motor_arm, desired_arm : ErrorStats
        The 2-DOF path differences normal to the motion (mm).
    """

    case: str
    group: str
    label: str
    path: str
    robot: str
    controller: str
    controller_file: str | None
    desired_motor: ErrorStats
    motor_arm: ErrorStats
    desired_arm: ErrorStats

    def stats(self, quantity: str) -> ErrorStats:
        """The statistics of one of ``desired_motor``, ``motor_arm``, ``desired_arm``."""
        if quantity not in QUANTITIES:
            raise ValueError(f"quantity {quantity!r} is unknown; use one of {', '.join(QUANTITIES)}")
        return getattr(self, quantity)

    def to_dict(self) -> dict[str, Any]:
        """The row as in ``results.json``."""
        out: dict[str, Any] = {"case": self.case, "path": self.path, "robot": self.robot,
                               "controller": self.controller, "controller_file": self.controller_file,
                               "group": self.group, "label": self.label}
        for q in QUANTITIES:
            out[q] = self.stats(q).to_dict()
        return out


@dataclass(frozen=True)
class DemoResult:
    """Everything :func:`~flexpath.studies.demo.run_demo` computed and wrote.

    Attributes
    ----------
    out_dir : pathlib.Path
        The output directory.
    rows : tuple of DemoRow
        The eight cases on the twin, in the paper's order.
    paper : tuple of DemoRow
        Table 1 of the paper, same cases.
    settings : dict
        Seeds, cycle, flexpath version, training summaries, run times.
    observations : dict
        The numbers the report's text is made of (circle geometry, shape and
        lag on the circle, share of the error in the circle).
    files : tuple of pathlib.Path
        The files written (see :data:`~flexpath.studies.demo.DEMO_FILES`).
    """

    out_dir: FsPath
    rows: tuple[DemoRow, ...]
    paper: tuple[DemoRow, ...]
    settings: dict[str, Any]
    observations: dict[str, Any] = field(default_factory=dict)
    files: tuple[FsPath, ...] = ()

    def row(self, case: str, *, paper: bool = False) -> DemoRow:
        """The twin's (or the paper's) row of ``case``."""
        for r in self.paper if paper else self.rows:
            if r.case == case:
                return r
        raise KeyError(f"case {case!r} is unknown; use one of {', '.join(c.case for c in CASES)}")

    def reduction(self, case: str, *, quantity: str = "desired_arm", paper: bool = False) -> float:
        """``1 − rms(case) / rms(its standard row)``; e.g. 0.68 means −68 %."""
        base = {c.case: c.baseline for c in CASES}[case]
        if base is None:
            raise ValueError(f"case {case!r} is a standard row; it has no baseline")
        a = self.row(case, paper=paper).stats(quantity).rms_mm
        b = self.row(base, paper=paper).stats(quantity).rms_mm
        return 1.0 - a / b

    def reductions(self) -> list[dict[str, Any]]:
        """Reductions of every learned row against its standard row, twin and paper."""
        out = []
        for c in CASES:
            if c.baseline is None:
                continue
            out.append({
                "case": c.case, "versus": c.baseline,
                "headline": c.case in HEADLINES,
                **{q: {"twin": self.reduction(c.case, quantity=q),
                       "paper": self.reduction(c.case, quantity=q, paper=True)} for q in QUANTITIES},
            })
        return out

    def to_dict(self) -> dict[str, Any]:
        """The content of ``results.json``."""
        return {
            "rows": [r.to_dict() for r in self.rows],
            "paper": [r.to_dict() for r in self.paper],
            "reductions": self.reductions(),
            "settings": self.settings,
            "observations": self.observations,
        }
