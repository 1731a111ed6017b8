"""How far one robot of a fleet is from the nominal robot of its type.

A variant ``kr6:variant=SEED`` (:func:`flexpath.robot.params.draw_variant`)
scatters the gear stiffness, damping, Coulomb and viscous friction and the
motor inertia relatively, the non-zero DH link lengths ``d``, ``a`` and the
encoder zero offsets absolutely.  :func:`robot_deviations` turns one robot
into flat table columns (per axis) and one scalar per *parameter group*, the
x axis of the "which tolerance hurts most" plot.

Columns
-------
``stiffness_rel_A1 … A6``, ``damping_rel_*``, ``coulomb_rel_*``,
``viscous_rel_*``, ``motor_inertia_rel_*``
    Relative deviations ``p / p_nominal − 1`` (0.1 = 10 % above nominal).
``link_d1_mm``, ``link_a2_mm`` …
    Deviation of each DH length that is non-zero on the nominal robot, mm.
``encoder_offset_A1_deg …``
    Encoder zero offset, deg (the nominal robot has none).
``dev_stiffness``, ``dev_damping``, ``dev_friction``, ``dev_motor_inertia``
    RMS over the group's relative deviations (dimensionless).
``dev_link_mm``, ``dev_encoder_deg``
    RMS over the group's absolute deviations, mm / deg.

The group scalar is an RMS (``sqrt(mean δ²)``), not a signed mean: a
controller trained on the nominal robot over- or under-compensates a robot
whose gears are stiffer or softer, so both signs can cost accuracy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flexpath.conventions import M_TO_MM, N_JOINTS
from flexpath.robot.params import RobotParams

__all__ = ["ParameterGroup", "PARAMETER_GROUPS", "robot_deviations", "deviation_columns"]

_AXES = tuple(f"A{j + 1}" for j in range(N_JOINTS))

#: [joints] key -> column stem of its relative deviation
_RELATIVE = {
    "gear_stiffness": "stiffness_rel",
    "gear_damping": "damping_rel",
    "coulomb_friction": "coulomb_rel",
    "viscous_friction": "viscous_rel",
    "motor_inertia": "motor_inertia_rel",
}


@dataclass(frozen=True)
class ParameterGroup:
    """A group of manufacturing tolerances summarised by one number.

    Attributes
    ----------
    name : str
        Short name (``stiffness``, ``link`` …).
    column : str
        Table column of the group's RMS deviation.
    label : str
        Axis label of the plot, with unit.
    scale : float
        Factor from the column's unit to the label's (100 for relative → %).
    stems : tuple of str
        Column stems (or prefixes) of the per-axis deviations in the group.
    unit : str
        Unit of the plotted values (after ``scale``).
    """

    name: str
    column: str
    label: str
    scale: float
    stems: tuple[str, ...]
    unit: str = "%"

    def members(self, columns) -> list[str]:
        """The per-axis deviation columns of this group among ``columns``."""
        return [c for c in columns if c.startswith(self.stems) and c != self.column]


#: The groups in plot order.
PARAMETER_GROUPS: tuple[ParameterGroup, ...] = (
    ParameterGroup("stiffness", "dev_stiffness", "gear stiffness, RMS deviation over axes (%)", 100.0,
                   ("stiffness_rel",)),
    ParameterGroup("damping", "dev_damping", "gear damping, RMS deviation over axes (%)", 100.0,
                   ("damping_rel",)),
    ParameterGroup("friction", "dev_friction", "friction (Coulomb + viscous), RMS deviation (%)", 100.0,
                   ("coulomb_rel", "viscous_rel")),
    ParameterGroup("motor_inertia", "dev_motor_inertia", "motor inertia, RMS deviation over axes (%)", 100.0,
                   ("motor_inertia_rel",)),
    ParameterGroup("link", "dev_link_mm", "DH link lengths, RMS deviation (mm)", 1.0, ("link_",), "mm"),
    ParameterGroup("encoder", "dev_encoder_deg", "encoder zero offsets, RMS (deg)", 1.0, ("encoder_offset",),
                   "deg"),
)


def _rms(x: list[float]) -> float:
    # sqrt(mean δ²)
    return float(np.sqrt(np.mean(np.square(x)))) if x else float("nan")


def robot_deviations(params: RobotParams, nominal: RobotParams | None = None) -> dict[str, float]:
    """Deviations of ``params`` from ``nominal`` as flat table columns.

    Parameters
    ----------
    params : RobotParams
        One robot, e.g. ``load_robot("kr6:variant=7")``.
    nominal : RobotParams, optional
        The reference robot; default ``params.nominal()`` (the training robot
        type, scatter removed).

    Returns
    -------
    dict
        Column name → value (see the module docstring); relative deviations
        as fractions, link lengths in mm, encoder offsets in deg.
    """
    nominal = params.nominal() if nominal is None else nominal
    out: dict[str, float] = {}
    j, j0 = params.section("joints"), nominal.section("joints")
    groups: dict[str, list[float]] = {g.name: [] for g in PARAMETER_GROUPS}
    for key, stem in _RELATIVE.items():
        v, v0 = np.asarray(j[key], float), np.asarray(j0[key], float)
        # δ = p / p_nominal − 1 (a nominal zero stays zero on every variant)
        rel = np.divide(v - v0, v0, out=np.zeros_like(v), where=v0 != 0)
        for axis, d in zip(_AXES, rel):
            out[f"{stem}_{axis}"] = float(d)
    for g in PARAMETER_GROUPS:
        for name, val in out.items():
            if any(name.startswith(s) for s in g.stems):
                groups[g.name].append(val)
    kin, kin0 = params.section("kinematics"), nominal.section("kinematics")
    for key in ("d", "a"):
        v, v0 = np.asarray(kin[key], float), np.asarray(kin0[key], float)
        for i in np.flatnonzero(v0 != 0):
            d_mm = float((v[i] - v0[i]) * M_TO_MM)
            out[f"link_{key}{i + 1}_mm"] = d_mm
            groups["link"].append(d_mm)
    off = np.asarray(params.data.get("encoder_offset_deg", [0.0] * N_JOINTS), float)
    off0 = np.asarray(nominal.data.get("encoder_offset_deg", [0.0] * N_JOINTS), float)
    for axis, d in zip(_AXES, off - off0):
        out[f"encoder_offset_{axis}_deg"] = float(d)
        groups["encoder"].append(float(d))
    for g in PARAMETER_GROUPS:
        out[g.column] = _rms(groups[g.name])
    return out


def deviation_columns(columns) -> list[str]:
    """The per-axis deviation columns among ``columns`` (group scalars left out)."""
    stems = tuple(s for g in PARAMETER_GROUPS for s in g.stems)
    group_cols = {g.column for g in PARAMETER_GROUPS}
    return [c for c in columns if c.startswith(stems) and c not in group_cols]
