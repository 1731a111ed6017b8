"""Robot parameter files: the built-in ``kr6``, user overrides, URDF, variants.

A robot *spec* is what the CLI's ``--robot`` takes:

* ``kr6`` — the built-in KR6-class twin (``robot/data/kr6.toml``);
* ``kr6:variant=SEED`` — another robot of the same type: manufacturing
  scatter drawn from the tolerances of the ``[variant]`` table with
  ``numpy.random.default_rng(SEED)``; the same seed always gives the same robot;
* ``path/to/robot.toml`` — a user's file with ``base = "kr6"`` that overrides
  any subset of keys (and may set ``urdf = "file.urdf"`` for its own
  kinematics and inertias); ``path/to/robot.toml:variant=SEED`` works too;
* ``SPEC:payload=KG`` (also after a variant, ``kr6:variant=3:payload=5``) —
  the robot carrying a payload its nominal model does not know: a solid
  0.1 m cube of ``KG`` kilograms centred on the TCP, added to the true
  robot only (:func:`with_payload`).  A robot file's top-level
  ``payload_kg`` does the same.  The robot *type* stays the same, so a
  controller trained without the payload runs with it;
* ``SPEC:physics=plain`` (``kr6:physics=plain``, also with the options above) —
  the robot without the optional physics the learner must not assume
  (:data:`PHYSICS_SWITCHES`, on in ``kr6`` and in the files ``flexpath robot
  init`` writes; :data:`KUKA_SWITCHES`, on in ``kr6`` and in those of KUKA
  robots): linear gears, no hysteresis, Coulomb and viscous friction only,
  the plain P → PI cascade with linear fine interpolation, uncoupled wrist
  motors (:func:`plain_physics`).  For ablation, and for the figures of the twin as it
  was before the switches; ``physics=full`` is the file as it is.
"""

from __future__ import annotations

import copy
import hashlib
import json
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path as FsPath
from typing import Any

import numpy as np
import tomli_w

from flexpath.conventions import DEG_TO_RAD, N_JOINTS
from flexpath.robot.limits import JointLimits

BUILTIN_ROBOTS = ("kr6",)
#: The servo's fine interpolations of the cycle commands (``controller.interpolation``; see
#: :meth:`flexpath.twin.dynamics.ElasticTwin._references` and ``robot/data/kr6.toml``).
INTERPOLATIONS = ("linear", "cubic", "cubic_lookahead")


#: The optional physics the learner must not assume (issue 25; sources in ``robot/data/kr6.toml``):
#: the keys that switch it on.  Absent, each is off; ``controller.interpolation = "cubic_lookahead"``
#: (the fine interpolation with look-ahead) is the other switch, a value of a key every file has.
PHYSICS_SWITCHES: tuple[tuple[str, str], ...] = (
    ("joints", "stiffness_ratio"), ("joints", "stiffness_knee_torque"),
    ("joints", "static_friction"), ("joints", "stribeck_velocity"),
    ("joints", "gear_hysteresis_torque"),
    ("controller", "velocity_feedforward"), ("controller", "acceleration_feedforward"),
    ("controller", "velocity_filter_hz"),
)
#: Optional physics of a KUKA robot: the coupling of its wrist motors (A4–A6; the A5/A6 motors sit in the
#: forearm and drive through the wrist axes).  On in ``kr6``; ``robot init`` writes it for a URDF it takes
#: for a KUKA robot (:func:`flexpath.robot.derive.wrist_coupling_rule`), not for other makes.
KUKA_SWITCHES: tuple[tuple[str, str], ...] = (("joints", "wrist_coupling"),)
#: Optional physics that is OFF in ``kr6`` (its keys commented out there, with values and sources) and that
#: ``robot init`` does not write: the true robot's coupling off the controller's by a fraction.
#: ``SPEC:physics=plain`` takes these out too.
OFF_SWITCHES: tuple[tuple[str, str], ...] = (("joints", "wrist_coupling_error"),)
#: The fine interpolation of the plain physics (:func:`plain_physics`).
PLAIN_INTERPOLATION = "linear"
#: ``SPEC:physics=…`` values.
PHYSICS_OPTIONS = ("full", "plain")


class RobotSpecError(ValueError):
    """A robot spec or parameter file is invalid; the message says what to fix."""


#: key -> (section, length or None for scalars/strings, kind)
_SCHEMA: dict[str, dict[str, tuple[int | None, str]]] = {
    "kinematics": {
        "d": (6, "float"), "a": (6, "float"), "alpha_deg": (6, "float"),
        "offset_deg": (6, "float"), "sign": (6, "float"), "tool": (3, "float"),
        "tool_rpy_deg": (3, "float"), "gravity": (3, "float"), "mastering_deg": (6, "float"),
    },
    "limits": {"lower_deg": (6, "float"), "upper_deg": (6, "float"), "max_speed_deg_s": (6, "float")},
    "inertia": {
        "mass": (6, "float"), "radius": (6, "float"), "com_fraction": (6, "float"),
        "com_offset": (6, "vec3"), "payload_mass": (None, "float"),
        "payload_com": (3, "float"), "payload_size": (None, "float"),
    },
    "joints": {
        "gear_ratio": (6, "float"), "motor_inertia": (6, "float"),
        "gear_stiffness": (6, "float"), "gear_damping": (6, "float"),
        "coulomb_friction": (6, "float"), "viscous_friction": (6, "float"),
        "torque_limit": (6, "float"), "encoder_counts_per_rev": (6, "float"),
        "balancer_a2": (None, "float"),
        # optional physics the learner must not assume (absent = off; see robot/data/kr6.toml)
        "stiffness_ratio": ((None, 6), "float"), "stiffness_knee_torque": (6, "float"),
        "static_friction": (6, "float"), "stribeck_velocity": (6, "float"),
        "gear_hysteresis_torque": (6, "float"),
        # the wrist motors' coupling [c45, c46, c56] (KUKA_SWITCHES) and the true robot's error on it (OFF_SWITCHES)
        "wrist_coupling": (3, "float"), "wrist_coupling_error": ((None, 3), "float"),
    },
    "controller": {
        "servo_rate_hz": (None, "float"), "position_gain": (6, "float"),
        "velocity_bandwidth": (6, "float"), "velocity_integral": (6, "float"),
        "interpolation": (None, "str"), "substeps": (None, "int"),
        # optional (absent = off; see robot/data/kr6.toml)
        "velocity_feedforward": (6, "float"), "velocity_filter_hz": (None, "float"),
        "measurement_delay_ticks": (None, "count"), "acceleration_feedforward": (6, "float"),
    },
    "noise": {
        "disturbance_torque": (6, "float"), "disturbance_corner_hz": (None, "float"),
        "encoder_noise_counts": (None, "float"),
    },
    "variant": {
        "gear_stiffness_rel": (None, "float"), "gear_damping_rel": (None, "float"),
        "friction_rel": (None, "float"), "motor_inertia_rel": (None, "float"),
        "link_length_abs": (None, "float"), "encoder_offset_abs_deg": (None, "float"),
    },
}
#: keys a robot file may leave out (the code derives them); see robot/data/kr6.toml
_OPTIONAL = {("controller", "substeps"), ("kinematics", "tool_rpy_deg"), ("controller", "measurement_delay_ticks"),
             *PHYSICS_SWITCHES, *KUKA_SWITCHES, *OFF_SWITCHES}
#: what the values of a key are, in its shape error (default: A1..A6)
_SHAPE_HINT = {("joints", "wrist_coupling"): "[c45, c46, c56], KUKA's $COUP_COMP[4,5], [4,6], [5,6]",
               ("joints", "wrist_coupling_error"): "the relative error of c45, c46, c56 on the true robot"}
#: the largest |wrist coupling| accepted (KUKA's machine data: 0.012–0.036; a motor shaft through a wrist axis
#: ahead of its own reduction couples by 1/ratio)
WRIST_COUPLING_MAX = 0.2
_TOP_KEYS = {"name", "description", "base", "urdf", "variant_seed", "encoder_offset_deg", "payload_kg",
             "tcp_frame", "locked_joints", "urdf_link_delta"}

_POSITIVE = {
    ("joints", "gear_ratio"), ("joints", "motor_inertia"), ("joints", "gear_stiffness"),
    ("joints", "torque_limit"), ("joints", "encoder_counts_per_rev"),
    ("controller", "servo_rate_hz"), ("controller", "position_gain"),
    ("controller", "velocity_bandwidth"), ("limits", "max_speed_deg_s"),
    ("inertia", "mass"), ("joints", "stiffness_knee_torque"), ("joints", "stribeck_velocity"),
}
#: physical sizes that may be zero (no payload, a point mass) but never negative
_NON_NEGATIVE = {("inertia", "radius"), ("inertia", "payload_mass"), ("inertia", "payload_size"),
                 ("joints", "static_friction"), ("controller", "velocity_filter_hz"),
                 ("joints", "gear_hysteresis_torque"), ("controller", "acceleration_feedforward")}


def same_robot_type(a: str, b: str) -> bool:
    """Whether two :attr:`RobotParams.type_id` strings are one robot type.

    Only the ``#HASH`` part is compared (the kinematics, limits, tool frame,
    locked joints and URDF); the name before it is for messages.
    """
    if "#" in a and "#" in b:
        return a.partition("#")[2] == b.partition("#")[2]
    return a == b


@dataclass(frozen=True)
class RobotParams:
    """All parameters of one (simulated) robot, validated.

    Attributes
    ----------
    name : str
        Display name; ``kr6``, ``kr6:variant=7``, a file name …
    data : dict
        The merged TOML content (SI units, see ``robot/data/kr6.toml``).
    source : str
        Where it came from (for error messages and records).
    urdf_path : str or None
        URDF file of the kinematics and inertias, if any.
    nominal_params : RobotParams or None
        For another robot of the type (:func:`draw_variant`): the nominal robot it
        was drawn from; None for a nominal robot.
    """

    name: str
    data: dict[str, Any]
    source: str = "builtin"
    urdf_path: str | None = None
    nominal_params: "RobotParams | None" = field(default=None, repr=False, compare=False)

    # --- typed accessors ------------------------------------------------
    def section(self, name: str) -> dict[str, Any]:
        return self.data[name]

    def arr(self, section: str, key: str) -> np.ndarray:
        """A parameter as a float array."""
        return np.asarray(self.data[section][key], dtype=float)

    @property
    def limits(self) -> JointLimits:
        lim = self.data["limits"]
        return JointLimits.from_degrees(lim["lower_deg"], lim["upper_deg"], lim["max_speed_deg_s"])

    @property
    def encoder_offset(self) -> np.ndarray:
        """Encoder zero offsets (rad): measured = true + offset (variants only)."""
        return np.asarray(self.data.get("encoder_offset_deg", [0.0] * N_JOINTS), float) * DEG_TO_RAD

    @property
    def encoder_resolution(self) -> np.ndarray:
        """Encoder quantum at the joint, rad."""
        j = self.data["joints"]
        return 2 * np.pi / (np.asarray(j["encoder_counts_per_rev"], float) * np.asarray(j["gear_ratio"], float))

    @property
    def type_id(self) -> str:
        """The robot *type*: ``NAME#HASH`` of the nominal robot's kinematics.

        Every robot of one type (``kr6``, ``kr6:variant=3``, …) has the same id;
        a robot file with other kinematics, limits or URDF has another.  A
        controller records it and is refused on a robot of another type
        (:func:`same_robot_type`: only the hash is compared, so the same robot
        under another name or file name is the same type).
        """
        nom = self.nominal()
        key = {k: nom.data.get(k) for k in ("kinematics", "limits", "tcp_frame", "locked_joints")
               if nom.data.get(k) is not None}
        h = hashlib.sha256(json.dumps(_plain(key), sort_keys=True).encode())
        if nom.urdf_path:
            h.update(FsPath(nom.urdf_path).read_bytes())
        base = str(nom.data.get("name", nom.name)).partition(":")[0]
        return f"{base}#{h.hexdigest()[:12]}"

    def nominal(self) -> "RobotParams":
        """The nominal robot of the same type (variant scatter removed)."""
        return self if self.nominal_params is None else self.nominal_params

    def updated(self, changes: dict[str, dict[str, Any]], *, name: str | None = None) -> "RobotParams":
        """A copy with some keys replaced, e.g. ``{"noise": {"encoder_noise_counts": 0}}``; validated."""
        data = _merge(self.data, changes, f"changes to {self.name}")
        _validate(data, f"changes to {self.name}")
        return RobotParams(name=name or self.name, data=data, source=self.source, urdf_path=self.urdf_path,
                           nominal_params=self.nominal_params)

    def to_toml(self) -> str:
        """The full parameter set as TOML text (what ``flexpath robot show`` prints)."""
        out = {k: v for k, v in self.data.items() if k != "base"}
        if self.urdf_path:
            out["urdf"] = self.urdf_path
        return tomli_w.dumps(_plain(out))


def _plain(obj):
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _builtin_data(name: str) -> dict[str, Any]:
    text = resources.files("flexpath.robot").joinpath("data", f"{name}.toml").read_text()
    return tomllib.loads(text)


def _merge(base: dict, over: dict, where: str) -> dict:
    out = copy.deepcopy(base)
    for key, val in over.items():
        if key in _SCHEMA:
            if not isinstance(val, dict):
                raise RobotSpecError(f"{where}: [{key}] must be a table")
            for k2, v2 in val.items():
                if k2 not in _SCHEMA[key]:
                    known = ", ".join(sorted(_SCHEMA[key]))
                    raise RobotSpecError(f"{where}: unknown key '{key}.{k2}'; known keys of [{key}]: {known}")
                out.setdefault(key, {})[k2] = v2
        elif key in _TOP_KEYS:
            out[key] = val
        else:
            raise RobotSpecError(
                f"{where}: unknown top-level key or table '{key}'; expected one of "
                f"{', '.join(sorted(_TOP_KEYS | set(_SCHEMA)))}"
            )
    return out


def _validate(data: dict, where: str) -> None:
    for sec, keys in _SCHEMA.items():
        if sec not in data:
            raise RobotSpecError(f"{where}: table [{sec}] missing")
        for key, (length, kind) in keys.items():
            if key not in data[sec]:
                if (sec, key) in _OPTIONAL:
                    continue
                raise RobotSpecError(f"{where}: key '{sec}.{key}' missing")
            val = data[sec][key]
            name = f"{sec}.{key}"
            if kind == "str":
                if not isinstance(val, str):
                    raise RobotSpecError(f"{where}: '{name}' must be a string")
                continue
            if kind == "int":
                if not isinstance(val, int) or val < 1:
                    raise RobotSpecError(f"{where}: '{name}' must be a positive integer, got {val!r}")
                continue
            if kind == "count":
                if not isinstance(val, int) or isinstance(val, bool) or val not in (0, 1):
                    raise RobotSpecError(f"{where}: '{name}' must be 0 or 1 (servo ticks), got {val!r}")
                continue
            try:
                arr = np.asarray(val, dtype=float)
            except (TypeError, ValueError):
                raise RobotSpecError(f"{where}: '{name}' must be numeric, got {val!r}") from None
            wants = [() if n is None else ((n, 3) if kind == "vec3" else (n,))
                     for n in (length if isinstance(length, tuple) else (length,))]
            if arr.shape not in wants:
                shape = " or ".join("a number" if not want else f"{want[0]} values"
                                    + (" of [x, y, z]" if kind == "vec3" else "") for want in wants)
                hint = _SHAPE_HINT.get((sec, key), "A1..A6")
                raise RobotSpecError(f"{where}: '{name}' must be {shape} ({hint}), got {val!r}")
            if not np.all(np.isfinite(arr)):
                raise RobotSpecError(f"{where}: '{name}' has a non-finite value")
            if (sec, key) in _POSITIVE and np.any(arr <= 0):
                raise RobotSpecError(f"{where}: '{name}' must be > 0, got {val!r}")
            if (sec, key) in _NON_NEGATIVE and np.any(arr < 0):
                raise RobotSpecError(f"{where}: '{name}' must be ≥ 0, got {val!r}")
    if np.any(np.asarray(data["joints"].get("stiffness_ratio", 1.0), float) < 1.0):
        raise RobotSpecError(f"{where}: 'joints.stiffness_ratio' (high-torque over low-torque gear stiffness) "
                             "must be ≥ 1 (1 = a linear gear), one number or one per axis A1..A6")
    if "wrist_coupling" in data["joints"]:
        c = np.asarray(data["joints"]["wrist_coupling"], float)
        if np.any(np.abs(c) >= WRIST_COUPLING_MAX):
            raise RobotSpecError(
                f"{where}: 'joints.wrist_coupling' [c45, c46, c56] must each be within ±{WRIST_COUPLING_MAX:g} "
                f"(KUKA's are 0.01–0.04, joint units), got {data['joints']['wrist_coupling']!r}")
    if "wrist_coupling_error" in data["joints"]:
        if "wrist_coupling" not in data["joints"]:
            raise RobotSpecError(f"{where}: 'joints.wrist_coupling_error' needs 'joints.wrist_coupling' "
                                 "(the controller's coupling [c45, c46, c56] that the true robot's differs from)")
        if np.any(np.abs(np.asarray(data["joints"]["wrist_coupling_error"], float)) >= 0.5):
            raise RobotSpecError(f"{where}: 'joints.wrist_coupling_error' (relative, e.g. 0.02 for 2 %) must be "
                                 "within ±0.5")
    if "stiffness_ratio" in data["joints"] and "stiffness_knee_torque" not in data["joints"]:
        raise RobotSpecError(f"{where}: 'joints.stiffness_ratio' needs 'joints.stiffness_knee_torque' "
                             "(the torque where the gear stiffens, N·m, A1..A6)")
    if ("static_friction" in data["joints"]) != ("stribeck_velocity" in data["joints"]):
        raise RobotSpecError(f"{where}: 'joints.static_friction' and 'joints.stribeck_velocity' "
                             "go together (the Stribeck friction law needs both)")
    if "gear_hysteresis_torque" in data["joints"]:
        over = np.asarray(data["joints"]["gear_hysteresis_torque"]) >= np.asarray(data["joints"]["torque_limit"])
        if over.any():
            raise RobotSpecError(
                f"{where}: 'joints.gear_hysteresis_torque' must be below 'joints.torque_limit' on every axis "
                f"(A{int(np.argmax(over)) + 1} is not); a gear's hysteresis loss is ~1–2 % of its rated torque")
    if data["controller"]["interpolation"] not in INTERPOLATIONS:
        raise RobotSpecError(f"{where}: 'controller.interpolation' must be one of "
                             f"{', '.join(map(repr, INTERPOLATIONS))}, got {data['controller']['interpolation']!r}")
    if "tcp_frame" in data and not isinstance(data["tcp_frame"], str):
        raise RobotSpecError(f"{where}: 'tcp_frame' must be the name of a URDF frame (a string)")
    locked = data.get("locked_joints", {})
    if not isinstance(locked, dict) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in locked.values()):
        raise RobotSpecError(f"{where}: [locked_joints] must map joint names to numbers (rad or m), "
                             "e.g. finger_joint = 0.0")
    lo, hi = np.asarray(data["limits"]["lower_deg"]), np.asarray(data["limits"]["upper_deg"])
    if np.any(lo >= hi):
        raise RobotSpecError(f"{where}: 'limits.lower_deg' must be below 'limits.upper_deg' on every axis")


def _load_file(path: FsPath) -> tuple[dict, str | None]:
    try:
        text = path.read_text()
    except OSError as exc:
        raise RobotSpecError(f"{path}: cannot read robot file ({exc.strerror})") from None
    try:
        user = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RobotSpecError(f"{path}: not valid TOML ({exc})") from None
    base = user.get("base", "kr6")
    if base not in BUILTIN_ROBOTS:
        raise RobotSpecError(f"{path}: base = {base!r} is unknown; use one of {', '.join(BUILTIN_ROBOTS)}")
    inherited = _builtin_data(base)
    if user.get("urdf") is not None:
        # the base's optional physics are sized for the base's gears and torques: a URDF robot has
        # them only where its own file sets them (``robot init`` writes them, derived for it)
        _drop_switches(inherited)
    data = _merge(inherited, user, str(path))
    data["name"] = user.get("name", path.stem)
    urdf = user.get("urdf")
    if urdf is not None:
        urdf_path = (path.parent / urdf).resolve()
        if not urdf_path.is_file():
            raise RobotSpecError(f"{path}: urdf = {urdf!r} not found (looked for {urdf_path})")
        urdf = str(urdf_path)
    return data, urdf


def draw_variant(params: RobotParams, seed: int) -> RobotParams:
    """Another robot of the same type: manufacturing scatter from ``[variant]``.

    Uniform scatter within the tolerances: gear stiffness, damping, friction and
    motor inertia relative (±), DH link lengths ``a``, ``d`` (non-zero ones) —
    for a URDF robot the non-zero components of its joint placements and
    flange — absolute (±, m), encoder zero offsets absolute (±, deg).  The same
    seed always gives the same robot.
    """
    rng = np.random.default_rng(seed)
    data = copy.deepcopy(params.data)
    tol = data["variant"]
    j = data["joints"]

    def rel(key: str, r: float) -> None:
        v = np.asarray(j[key], float)
        j[key] = (v * (1.0 + rng.uniform(-r, r, v.shape))).tolist()

    rel("gear_stiffness", tol["gear_stiffness_rel"])
    rel("gear_damping", tol["gear_damping_rel"])
    coulomb = np.asarray(j["coulomb_friction"], float)
    rel("coulomb_friction", tol["friction_rel"])
    if "static_friction" in j:  # breakaway friction scatters with the Coulomb friction (no draw of its own)
        j["static_friction"] = (np.asarray(j["static_friction"], float)
                                * np.asarray(j["coulomb_friction"], float) / coulomb).tolist()
    rel("viscous_friction", tol["friction_rel"])
    rel("motor_inertia", tol["motor_inertia_rel"])
    kin = data["kinematics"]
    for key in ("d", "a"):
        v = np.asarray(kin[key], float)
        dv = rng.uniform(-tol["link_length_abs"], tol["link_length_abs"], v.shape) * (v != 0)
        kin[key] = (v + dv).tolist()
    data["encoder_offset_deg"] = rng.uniform(
        -tol["encoder_offset_abs_deg"], tol["encoder_offset_abs_deg"], N_JOINTS
    ).tolist()
    if params.urdf_path:
        # a URDF robot's link lengths: the non-zero components of its joint
        # placements and of the flange (applied in robot.model.build_urdf_model)
        data["urdf_link_delta"] = rng.uniform(
            -tol["link_length_abs"], tol["link_length_abs"], (N_JOINTS + 1, 3)).tolist()
    data["variant_seed"] = int(seed)
    name = f"{params.name}:variant={seed}"
    data["name"] = name
    return RobotParams(name=name, data=data, source=params.source, urdf_path=params.urdf_path,
                       nominal_params=params.nominal())


def with_payload(params: RobotParams, kg: float) -> RobotParams:
    """``params`` carrying ``kg`` more payload that its nominal model does not know (see the module docstring).

    The payload is the true robot's alone (``payload_kg``, added to any it
    has); :meth:`RobotParams.nominal` stays the robot without it.

    Raises
    ------
    RobotSpecError
        ``kg`` is not a finite number ≥ 0.
    """
    kg = float(kg)
    if not np.isfinite(kg) or kg < 0:
        raise RobotSpecError(f"robot {params.name!r}: a payload must be a finite mass ≥ 0 kg, got {kg!r}")
    data = copy.deepcopy(params.data)
    data["payload_kg"] = float(data.get("payload_kg", 0.0)) + kg
    name = f"{params.name}:payload={kg:g}"
    data["name"] = name
    return RobotParams(name=name, data=data, source=params.source, urdf_path=params.urdf_path,
                       nominal_params=params.nominal())


def without_payload(params: RobotParams) -> RobotParams:
    """``params`` without the payload its nominal model does not know (``payload_kg``); itself if it has none.

    The robot as it was mastered, before that payload was mounted.
    """
    if not params.data.get("payload_kg"):
        return params
    data = {k: v for k, v in params.data.items() if k != "payload_kg"}
    return RobotParams(name=params.name, data=data, source=params.source, urdf_path=params.urdf_path,
                       nominal_params=params.nominal_params)


def _drop_switches(data: dict) -> None:
    """Switch the optional physics off in ``data`` (in place).

    The keys of :data:`PHYSICS_SWITCHES`, :data:`KUKA_SWITCHES` and :data:`OFF_SWITCHES` are
    removed, and a ``cubic_lookahead`` fine interpolation becomes :data:`PLAIN_INTERPOLATION`.
    """
    for sec, key in PHYSICS_SWITCHES + KUKA_SWITCHES + OFF_SWITCHES:
        data[sec].pop(key, None)
    if data["controller"].get("interpolation") == "cubic_lookahead":
        data["controller"]["interpolation"] = PLAIN_INTERPOLATION


def plain_physics(params: RobotParams) -> RobotParams:
    """``params`` without the optional physics (:data:`PHYSICS_SWITCHES`, :data:`KUKA_SWITCHES`, :data:`OFF_SWITCHES`; ``SPEC:physics=plain``).

    The keys are removed and a ``cubic_lookahead`` fine interpolation becomes
    ``linear``; every other value (gears, friction, servo gains, a variant's
    scatter, a payload) stays.  The robot type stays the same.
    """
    def strip(data: dict) -> dict:
        data = copy.deepcopy(data)
        _drop_switches(data)
        data["name"] = f"{params.name}:physics=plain"
        return data

    nominal = None if params.nominal_params is None else plain_physics(params.nominal_params)
    data = strip(params.data)
    return RobotParams(name=data["name"], data=data, source=params.source, urdf_path=params.urdf_path,
                       nominal_params=nominal)


def _spec_options(spec: str, opt: str) -> tuple[int | None, float | None, str]:
    """The variant seed, payload and physics of the options ``opt`` of a robot spec.

    ``variant=S``, ``payload=KG``, ``physics=full|plain``.
    """
    seed = payload = None
    physics = ""
    for item in opt.split(":") if opt else ():
        key, _, val = item.partition("=")
        if key == "variant" and val.strip().lstrip("-").isdigit() and seed is None:
            seed = int(val)
            if seed < 0:
                raise RobotSpecError(f"robot spec {spec!r}: the variant seed must be ≥ 0")
        elif key == "payload" and payload is None:
            try:
                payload = float(val)
            except ValueError:
                payload = float("nan")
            if not np.isfinite(payload) or payload < 0:
                raise RobotSpecError(f"robot spec {spec!r}: the payload must be a mass ≥ 0 in kg, e.g. "
                                     "kr6:payload=5")
        elif key == "physics" and not physics:
            if val not in PHYSICS_OPTIONS:
                raise RobotSpecError(f"robot spec {spec!r}: physics must be one of {', '.join(PHYSICS_OPTIONS)}, "
                                     "e.g. kr6:physics=plain")
            physics = val
        else:
            raise RobotSpecError(f"robot spec {spec!r}: expected NAME, NAME:variant=SEED with an integer SEED, "
                                 "and/or :payload=KG, :physics=plain")
    return seed, payload, physics


def load_robot(spec: str | RobotParams) -> RobotParams:
    """Resolve a robot spec (see the module docstring) to validated parameters.

    Raises
    ------
    RobotSpecError
        Unknown robot, unreadable/invalid file (naming file and key), bad variant seed.
    """
    if isinstance(spec, RobotParams):
        return spec
    base_spec, _, opt = spec.partition(":")
    seed, payload, physics = _spec_options(spec, opt)
    if base_spec in BUILTIN_ROBOTS:
        data, urdf, source = _builtin_data(base_spec), None, "builtin"
        where = f"built-in robot {base_spec!r}"
    else:
        path = FsPath(base_spec)
        if not path.suffix == ".toml":
            raise RobotSpecError(
                f"robot spec {spec!r}: unknown robot; use one of {', '.join(BUILTIN_ROBOTS)}, "
                "NAME:variant=SEED, or a TOML file with base = \"kr6\""
            )
        if not path.is_file():
            raise RobotSpecError(f"{path}: robot file not found")
        data, urdf = _load_file(path)
        source, where = str(path), str(path)
    _validate(data, where)
    params = RobotParams(name=data.get("name", base_spec), data=data, source=source, urdf_path=urdf)
    if "payload_kg" in data:  # the file's own unknown payload: not in its nominal model
        kg = data.get("payload_kg")
        if isinstance(kg, bool) or not isinstance(kg, (int, float)) or not np.isfinite(kg) or kg < 0:
            raise RobotSpecError(f"{where}: 'payload_kg' must be a mass ≥ 0 in kg, got {kg!r}")
        nominal = {k: v for k, v in data.items() if k != "payload_kg"}
        params = RobotParams(name=params.name, data=data, source=source, urdf_path=urdf,
                             nominal_params=RobotParams(name=params.name, data=nominal, source=source,
                                                        urdf_path=urdf))
    if physics == "plain":
        params = plain_physics(params)
    if seed is not None:
        params = draw_variant(params, seed)
    if payload is not None:
        params = with_payload(params, payload)
    return params
