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

from dataclasses import dataclass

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
