"""What a robot file makes of a robot: modes per joint, integration step, limits, and
which values were derived by the rules of :mod:`flexpath.robot.derive` versus given.

``flexpath robot show`` and ``flexpath robot check`` print :func:`explain`.  The
modes, damping, servo-loop stability and integration step are those of
:func:`flexpath.robot.stability.check_dynamics` (at the mastering pose ``q_M``);
added here: the coupled locked-motor modes ``√eig(M(q_M)⁻¹ K) / 2π``, the
limits, the bound on a learned correction per joint
(:func:`flexpath.robot.derive.correction_limits_deg`), the share of the torque limit gravity needs at ``q_M``, where the
built-in paths go, and the provenance of every derived value.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flexpath.conventions import DEG_TO_RAD, N_JOINTS, RAD_TO_DEG
from flexpath.paths import load_path
from flexpath.paths.path import PathError
from flexpath.paths.workspace import on_the_floor
from flexpath.robot.derive import (
    RULES,
    SWITCH_RULES,
    correction_limits_deg,
    derive_from_urdf,
    physics_switches,
    wrist_coupling_rule,
)
from flexpath.robot.model import RobotModel
from flexpath.robot.params import RobotParams, _builtin_data, load_robot
from flexpath.robot.stability import check_dynamics


@dataclass(frozen=True)
class RobotExplanation:
    """The facts ``robot show/check`` print (SI units, per joint A1..A6)."""

    name: str
    source: str
    type_id: str
    urdf: str | None
    joint_names: list[str]
    locked: dict[str, float]
    home_deg: np.ndarray
    link_inertia: np.ndarray
    motor_inertia: np.ndarray
    stiffness: np.ndarray
    damping_ratio: np.ndarray
    locked_mode_hz: np.ndarray
    coupled_modes_hz: np.ndarray
    free_mode_hz: np.ndarray
    step_s: float
    dynamics: object
    lower_deg: np.ndarray
    upper_deg: np.ndarray
    speed_deg_s: np.ndarray
    torque_limit: np.ndarray
    gravity_share: np.ndarray
    correction_limit_deg: np.ndarray
    provenance: dict[str, str] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)

    def to_text(self) -> str:
        """A human-readable summary (what the CLI prints)."""
        ax = [f"A{j + 1}" for j in range(N_JOINTS)]
        out = [f"robot {self.name}  (type {self.type_id}; source {self.source})"]
        if self.urdf:
            out.append(f"URDF {self.urdf}")
            out.append("joints " + ", ".join(f"{a} = {n}" for a, n in zip(ax, self.joint_names)))
            if self.locked:
                out.append("locked " + ", ".join(f"{k} = {v:g}" for k, v in self.locked.items()))
        out.append("home pose (deg) " + " ".join(f"{v:.1f}" for v in self.home_deg))
        rows = [
            ("link inertia M_jj (kg·m²)", self.link_inertia, "{:.4g}"),
            ("motor inertia B (kg·m²)", self.motor_inertia, "{:.4g}"),
            ("gear stiffness K (N·m/rad)", self.stiffness, "{:.4g}"),
            ("lower limit (deg)", self.lower_deg, "{:.1f}"),
            ("upper limit (deg)", self.upper_deg, "{:.1f}"),
            ("max speed (deg/s)", self.speed_deg_s, "{:.1f}"),
            ("torque limit (N·m)", self.torque_limit, "{:.4g}"),
            ("gravity at home / limit", self.gravity_share, "{:.2f}"),
            ("correction limit (deg)", self.correction_limit_deg, "{:.2f}"),
        ]
        w = max(len(r[0]) for r in rows)
        out.append(" " * w + "".join(f"{a:>11}" for a in ax))
        for label, vals, fmt in rows:
            out.append(label.ljust(w) + "".join(f"{fmt.format(v):>11}" for v in vals))
        out.append("coupled locked-motor modes (Hz) " + " ".join(f"{f:.1f}" for f in self.coupled_modes_hz))
        out += [line for line in self.dynamics.lines() if "problem:" not in line]
        if self.provenance:
            out.append("values:")
            for key, how in self.provenance.items():
                out.append(f"  {key:<30} {how}")
        out += [f"problem: {p}" for p in self.problems]
        if not self.problems:
            out.append("check: ok")
        return "\n".join(out)


def explain(spec: str | RobotParams, *, derived: bool = True, paths: bool = False) -> RobotExplanation:
    """Explain robot ``spec`` (see the module docstring).

    Parameters
    ----------
    derived : bool
        Compare the values with what the derivation rules give for the same URDF
        (``provenance``): ``derived (rule)``, ``from URDF``, ``given`` or ``kr6``.
    paths : bool
        Also plan the built-in ``reference``, ``circles`` and ``calibration`` on
        the robot; a path it cannot follow is a problem.
    """
    params = load_robot(spec)
    model = RobotModel.from_params(params)
    j = params.section("joints")
    q_h = params.arr("kinematics", "mastering_deg") * DEG_TO_RAD
    M = model.mass_matrix(q_h)
    I = np.diag(M).copy()
    K, D, B = (np.asarray(j[k], float) for k in ("gear_stiffness", "gear_damping", "motor_inertia"))
    tau = np.asarray(j["torque_limit"], float)
    w2 = np.linalg.eigvals(np.linalg.solve(M, np.diag(K))).real
    dyn = check_dynamics(params, model)
    g = np.abs(model.gravity_torque(q_h))
    g[1] *= 1.0 - float(j["balancer_a2"])
    lim = params.section("limits")
    names = [str(n) for n in model.model.names[1:]] if params.urdf_path else [f"A{i + 1}" for i in range(N_JOINTS)]
    problems: list[str] = list(dyn.problems)
    share = g / tau
    for i in np.flatnonzero(share > 0.8):
        problems.append(f"A{i + 1}: gravity at the home pose needs {100 * share[i]:.0f} % of the torque limit "
                        "(raise joints.torque_limit or lower the payload)")
    provenance = _provenance(params) if derived else {}
    if paths:
        nominal = RobotModel.from_params(params.nominal())
        for name in ("reference", "circles", "calibration"):
            try:
                p = load_path(name, nominal)
            except PathError as exc:
                problems.append(str(exc))
                continue
            if on_the_floor(params.section("kinematics")["gravity"]) and p.x[:, 2].min() < 0.0:
                problems.append(f"path {name}: the TCP goes to z = {p.x[:, 2].min():.3f} m, below the base plane "
                                "the robot stands on; move or shrink the path")
            place = p.meta.get("placement")
            where = "the KR6's program as written" if place is None else f"placed at scale {place['scale']:.3f}"
            if place and "offset_m" in place:
                where += (f" about its centre, moved by ({place['offset_reach'][0]:+.1f} R radially, "
                          f"{place['offset_reach'][1]:+.1f} R up)")
            if place and "raised_to_m" in place:
                where += f", poses below z = {place['raised_to_m']:.2f} m raised to it"
            elif place and "lift_m" in place:
                where += f", lifted by {place['lift_m']:.3f} m"
            provenance[f"path {name}"] = (f"{where}, {p.n} cycles, x {p.x[:, 0].min():.3f}…{p.x[:, 0].max():.3f} m, "
                                          f"z {p.x[:, 2].min():.3f}…{p.x[:, 2].max():.3f} m")
    return RobotExplanation(
        name=params.name, source=params.source, type_id=params.type_id, urdf=params.urdf_path,
        joint_names=names, locked=dict(params.data.get("locked_joints") or {}), home_deg=q_h * RAD_TO_DEG,
        link_inertia=I, motor_inertia=B, stiffness=K, damping_ratio=np.asarray(dyn.damping_ratio),
        locked_mode_hz=np.asarray(dyn.locked_mode_hz),
        coupled_modes_hz=np.sort(np.sqrt(np.maximum(w2, 0))) / (2 * np.pi),
        free_mode_hz=np.asarray(dyn.free_mode_hz), step_s=dyn.step_s, dynamics=dyn,
        lower_deg=np.asarray(lim["lower_deg"], float), upper_deg=np.asarray(lim["upper_deg"], float),
        speed_deg_s=np.asarray(lim["max_speed_deg_s"], float), torque_limit=tau, gravity_share=share,
        correction_limit_deg=correction_limits_deg(params.nominal()), provenance=provenance, problems=problems)


def _provenance(params: RobotParams) -> dict[str, str]:
    """``section.key`` → derived (rule) / from URDF / given / kr6, for the keys the rules cover."""
    out: dict[str, str] = {}
    nominal = params.nominal()
    if nominal.urdf_path:
        ref = derive_from_urdf(nominal.urdf_path, tcp=nominal.data.get("tcp_frame"),
                               lock=nominal.data.get("locked_joints"), name=nominal.name).data
        def follows(sec: str, key: str, rule_value) -> bool:
            return np.allclose(np.asarray(nominal.data[sec][key], float), np.asarray(rule_value, float),
                               rtol=2e-3, atol=1e-9)

        for (sec, key), rule in RULES.items():
            same = follows(sec, key, ref[sec][key])
            out[f"{sec}.{key}"] = (f"derived ({rule})" if "URDF" not in rule else rule) if same else "given"
        rule_values = physics_switches(nominal.data)
        for (sec, key), rule in SWITCH_RULES.items():  # the optional physics, on unless left out
            if key in nominal.data[sec]:
                same = follows(sec, key, rule_values[(sec, key)])
                out[f"{sec}.{key}"] = f"switched on, derived ({rule})" if same else "switched on, given"
            else:
                out[f"{sec}.{key}"] = ("OFF (not in the file; `flexpath robot init` writes it on: "
                                       f"{key} = {rule_values[(sec, key)]})")
        coupling, why = wrist_coupling_rule(nominal.urdf_path, nominal.data["joints"]["gear_ratio"])
        if "wrist_coupling" in nominal.data["joints"]:
            same = coupling is not None and follows("joints", "wrist_coupling", coupling)
            out["joints.wrist_coupling"] = f"switched on, derived ({why})" if same else "switched on, given"
        else:
            out["joints.wrist_coupling"] = (f"OFF ({why})" if coupling is None else
                                            f"OFF (not in the file; `flexpath robot init` writes it on: {why}, "
                                            f"wrist_coupling = {coupling})")
        return out
    kr6 = _builtin_data("kr6")
    for sec, keys in kr6.items():
        if not isinstance(keys, dict):
            continue
        for key, val in keys.items():
            if key not in nominal.data[sec]:
                out[f"{sec}.{key}"] = "OFF (the built-in kr6 has it on)"
            elif nominal.data[sec][key] != val:
                out[f"{sec}.{key}"] = "given"
    if not out:
        out["all"] = "the built-in kr6's"
    return out
