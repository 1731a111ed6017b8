"""The controller file: versions 1–6, what each holds, how an older reader refuses a newer file.

:meth:`FeedforwardController.save <flexpath.controller.feedforward.FeedforwardController.save>`,
``load``, ``to_dict`` and ``from_dict`` delegate here.  This module knows the document, not the
class: :func:`to_document` reads a controller's attributes, :func:`read_fields` returns the
keyword arguments to build one.

File format
-----------
A small JSON file::

    {"format": "flexpath-controller", "version": 2, "cycle_s": 0.012,
     "n_d": 15, "joints": 6, "r": [[r(1,1) … r(1,6)], …, [r(n_d,1) … r(n_d,6)]],
     "schedule": {"feature": "tcp_lever_arm_squared", "psi_ref_m2": [ψ̄_1 … ψ̄_6],
                  "s": [[s(1,1) … s(1,6)], …], "bounds": [[ψ̃_min …], [ψ̃_max …]] | null},
     "coupling": [[c(1,1) … c(1,6)], …] | null,
     "trained_on": {"robot": …, "path": …, "mode": …, "created": …},
     "model_quality": {…}}

``r`` (and ``s``) are stored row ``i`` = preview step ``i``, column = joint, as
``(n_d, 6)`` arrays.  ``schedule`` is absent (or ``null``) for a plain Eq. 4
controller; version 1 files (no schedule) are still read.

Versions: a controller with the lever-arm schedule (or none) and no
coupling is written as version 2, readable by every flexpath since the
schedule; one with another schedule feature (``"joint_inertia"``; its
``psi_ref_m2`` then holds ``ψ̄`` in the feature's unit) or a ``coupling`` is
written as version 3, which older readers refuse with "written by a newer
flexpath; upgrade flexpath"; one with a static compensation (``"static":
{"feature": "gravity_torque+placements", "compliance_rad_per_nm": [κ_1 … κ_6],
"offset_rad": [o_1 … o_6], "placements_m": {"A2.x": β, …}, "frame": [t, ω],
"quality": {…}}``, :mod:`flexpath.method.static`)
as version 4, so that no older reader drops it silently.  A file of a
lower version with another feature, a coupling or a static block is
refused as edited.  Written atomically
(:func:`flexpath.io.atomic_write_text`).
``elastic`` (version 5: ``"elastic": {"model": "rigid_body_dynamics",
"gear_compliance_rad_per_nm": [κ_1 … κ_6]}``) carries the gear
deflection of the desired motion; version 4 readers refuse it.
``servo`` (version 6: ``"servo": {"model": "cascade_p_pi", "terms": [...],
"friction_speed_rad_s": ε, "cycle_s": T, "coef": [[c_1 … c_6] per joint],
"quality": {…}}``, :meth:`flexpath.method.servo.ServoModel.to_dict`) carries
the identified servo cascade; version 5 readers refuse it.

A file is always written with the lowest version that holds everything in it
(:func:`to_document`), so a controller without the newer parts stays readable by
older flexpath; a reader refuses a version above :data:`READ_VERSIONS` with
"upgrade flexpath" and a newer block in a file of a lower version as edited.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from flexpath.conventions import N_JOINTS
from flexpath.io import atomic_write_text
from flexpath.method.feedforward import (
    COUPLED_PARTNER,
    ELASTIC_MODEL,
    SCHEDULE_FEATURE,
    SCHEDULE_FEATURES,
    ControllerError,
)
from flexpath.method.servo import ServoModel, ServoModelError
from flexpath.method.static import StaticCompensation

#: ``"format"`` field of a controller file.
FORMAT_NAME: str = "flexpath-controller"

#: ``"version"`` field of the controller files this code writes for a plain or lever-arm
#: scheduled controller without coupling (see the module docstring: version 3 otherwise).
FORMAT_VERSION: int = 2

#: Version of the files with another schedule feature or a main-axis coupling.
FORMAT_VERSION_FEATURES: int = 3

#: Version of the files with a static compensation (:mod:`flexpath.method.static`).
FORMAT_VERSION_STATIC: int = 4

#: Version of the files with the gear deflection of the desired motion (``elastic``).
FORMAT_VERSION_ELASTIC: int = 5

#: Version of the files with an identified servo model (``servo``, :mod:`flexpath.method.servo`).
FORMAT_VERSION_SERVO: int = 6

#: Versions this code reads (1: no lever-arm schedule; 3: other features, coupling; 4: static; 5: elastic;
#: 6: servo model).
READ_VERSIONS: tuple[int, ...] = (1, 2, 3, 4, 5, 6)

_JOINT_NAMES = tuple(f"A{j + 1}" for j in range(N_JOINTS))


def _field_needs_version(source: str, field: str, what: str, version: int, needed: int) -> None:
    """Refuse a field that files of ``version`` cannot hold (an edited file), naming the file, field and fix."""
    if version < needed:
        raise ControllerError(f"{source}: field {field!r} is set but version {version} files have no {what}; "
                              f"the file was edited — set version {needed} or restore it")


def _finite_or_none(obj: Any) -> Any:
    """Copy of a JSON-like object with NaN/inf floats replaced by None."""
    if isinstance(obj, Mapping):
        return {str(k): _finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_or_none(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _finite_or_none(obj.tolist())
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


# ------------------------------------------------------------------ write
def _version(ctrl: Any) -> int:
    """The lowest file version that holds everything ``ctrl`` carries."""
    new = ctrl.coupled or (ctrl.scheduled and ctrl.feature != SCHEDULE_FEATURE)
    return (FORMAT_VERSION_SERVO if ctrl.servo is not None
            else FORMAT_VERSION_ELASTIC if ctrl.elastic
            else FORMAT_VERSION_STATIC if ctrl.static is not None
            else FORMAT_VERSION_FEATURES if new else FORMAT_VERSION)


def to_document(ctrl: Any) -> dict[str, Any]:
    """The JSON document of a controller (see the module docstring).

    Parameters
    ----------
    ctrl : FeedforwardController
        The controller.

    Returns
    -------
    dict
        JSON-serialisable; non-finite numbers of ``static``, ``servo``,
        ``trained_on`` and ``model_quality`` are written as null.
    """
    doc = {
        "format": FORMAT_NAME,
        "version": _version(ctrl),
        "cycle_s": ctrl.cycle_s,
        "n_d": ctrl.n_d,
        "joints": N_JOINTS,
        "r": ctrl.r.tolist(),
        "schedule": None if ctrl.s is None else {
            "feature": ctrl.feature,
            "psi_ref_m2": ctrl.psi_ref.tolist(),
            "s": ctrl.s.tolist(),
            "bounds": None if ctrl.psi_bounds is None else ctrl.psi_bounds.tolist(),
        },
    }
    if ctrl.coupled:
        doc["coupling"] = ctrl.coupling.tolist()
    if ctrl.static is not None:
        doc["static"] = _finite_or_none(ctrl.static.to_dict())
    if ctrl.elastic:
        doc["elastic"] = {"model": ELASTIC_MODEL, "gear_compliance_rad_per_nm": ctrl.gear_compliance.tolist()}
    if ctrl.servo is not None:
        doc["servo"] = _finite_or_none(ctrl.servo.to_dict())
    doc["trained_on"] = _finite_or_none(ctrl.trained_on)
    doc["model_quality"] = _finite_or_none(ctrl.model_quality)
    return doc


def write_document(doc: Mapping[str, Any], path: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
    """Write a controller document as indented JSON, atomically; an existing file only with ``overwrite``."""
    text = json.dumps(doc, indent=2, allow_nan=False) + "\n"
    return atomic_write_text(path, text, overwrite=overwrite)


# ------------------------------------------------------------------- read
def read_document(path: str | os.PathLike[str]) -> Any:
    """The JSON document of a controller file, refusing damaged JSON and NaN/Infinity, naming the file.

    Raises
    ------
    ControllerError
        Not valid JSON, or a non-finite number constant in it.
    FileNotFoundError
        The file does not exist.
    """
    p = Path(path)
    text = p.read_text(encoding="utf-8")

    def _no_constants(name: str) -> float:
        raise ControllerError(f"{p}: non-finite number {name} in the file; retrain the controller")

    try:
        return json.loads(text, parse_constant=_no_constants)
    except json.JSONDecodeError as exc:
        raise ControllerError(
            f"{p}: not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno}); "
            "the file is damaged — restore it or retrain"
        ) from None


def _read_version(d: Any, source: str) -> int:
    """The header: a JSON object of this format in a version this code reads; returns the version."""
    if not isinstance(d, Mapping):
        raise ControllerError(f"{source}: top level must be a JSON object, got {type(d).__name__}")
    fmt = d.get("format")
    if fmt != FORMAT_NAME:
        raise ControllerError(
            f"{source}: field 'format' is {fmt!r}, expected {FORMAT_NAME!r}; "
            "this is not a flexpath controller file"
        )
    version = d.get("version")
    if isinstance(version, bool) or version not in READ_VERSIONS:
        hint = (
            "it was written by a newer flexpath; upgrade flexpath"
            if isinstance(version, int) and version > max(READ_VERSIONS)
            else "retrain the controller or convert the file"
        )
        raise ControllerError(
            f"{source}: field 'version' is {version!r}, this flexpath reads versions "
            f"{', '.join(map(str, READ_VERSIONS))}; {hint}"
        )
    return version


def _read_sizes(d: Mapping[str, Any], source: str, expect_cycle_s: float | None) -> tuple[Any, int]:
    """The required fields ``cycle_s`` (the robot's cycle if expected), ``n_d`` and ``joints``."""
    for key in ("cycle_s", "n_d", "joints", "r"):
        if key not in d:
            raise ControllerError(f"{source}: field {key!r} missing; expected cycle_s, n_d, joints, r")
    cycle_s = d["cycle_s"]
    if isinstance(cycle_s, bool) or not isinstance(cycle_s, (int, float)) or not (
        math.isfinite(cycle_s) and cycle_s > 0
    ):
        raise ControllerError(f"{source}: field 'cycle_s' is {cycle_s!r}, expected a cycle > 0 in s")
    if expect_cycle_s is not None and abs(cycle_s - expect_cycle_s) > 1e-9:
        raise ControllerError(
            f"{source}: field 'cycle_s' is {cycle_s * 1e3:g} ms but the robot runs at "
            f"{expect_cycle_s * 1e3:g} ms; use a controller trained at {expect_cycle_s * 1e3:g} ms "
            "(a controller's r depend on the cycle)"
        )
    n_d = d["n_d"]
    if isinstance(n_d, bool) or not isinstance(n_d, int) or n_d < 1:
        raise ControllerError(f"{source}: field 'n_d' is {n_d!r}, expected an integer >= 1")
    if d["joints"] != N_JOINTS:
        raise ControllerError(
            f"{source}: field 'joints' is {d['joints']!r}, expected {N_JOINTS}; flexpath "
            f"controls {N_JOINTS}-axis robots"
        )
    return cycle_s, n_d


def _read_r(value: Any, source: str, n_d: int) -> np.ndarray:
    """The coefficients ``r``: ``(n_d, 6)`` finite numbers."""
    try:
        r = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ControllerError(
            f"{source}: field 'r' is not a numeric array; expected {n_d} rows of {N_JOINTS} numbers"
        ) from None
    if r.shape != (n_d, N_JOINTS):
        raise ControllerError(
            f"{source}: field 'r' has shape {r.shape}, expected (n_d, joints) = ({n_d}, {N_JOINTS}); "
            "the file is truncated or edited — retrain or restore it"
        )
    if not np.all(np.isfinite(r)):
        i, j = (int(v) for v in np.argwhere(~np.isfinite(r))[0])
        raise ControllerError(
            f"{source}: field 'r' has a non-finite value at row {i} (preview step {i + 1}), "
            f"joint {_JOINT_NAMES[j]}; retrain the controller"
        )
    return r


def _read_schedule_bounds(sched: Mapping[str, Any], source: str) -> np.ndarray | None:
    """``schedule.bounds``: null, or ``[[6 lower], [6 upper]]`` finite with lower <= upper."""
    if sched.get("bounds") is None:
        return None
    try:
        bounds = np.array(sched["bounds"], dtype=float)
    except (TypeError, ValueError):
        bounds = np.full(1, np.nan)
    if bounds.shape != (2, N_JOINTS) or not np.all(np.isfinite(bounds)) or np.any(bounds[0] > bounds[1]):
        raise ControllerError(
            f"{source}: field 'schedule.bounds' must be null or [[{N_JOINTS} lower], "
            f"[{N_JOINTS} upper]] finite numbers with lower <= upper; retrain or restore the file"
        )
    return bounds


def _read_schedule(sched: Any, source: str, version: int, n_d: int) -> dict[str, Any]:
    """The ``schedule`` block: the fields ``feature``, ``s``, ``psi_ref``, ``psi_bounds`` (None without one)."""
    if sched is not None:
        _field_needs_version(source, "schedule", "schedule", version, 2)
    if sched is None:
        return {"s": None, "psi_ref": None, "psi_bounds": None, "feature": SCHEDULE_FEATURE}
    known = (SCHEDULE_FEATURE,) if version < 3 else tuple(SCHEDULE_FEATURES)
    if not isinstance(sched, Mapping) or sched.get("feature") not in known:
        raise ControllerError(
            f"{source}: field 'schedule' must be null or an object with feature "
            f"{' or '.join(map(repr, known))} (version {version}), psi_ref_m2 and s; retrain the controller"
        )
    feature = sched["feature"]
    try:
        s_arr = np.array(sched["s"], dtype=float)
        psi_ref = np.array(sched["psi_ref_m2"], dtype=float)
    except (KeyError, TypeError, ValueError):
        raise ControllerError(
            f"{source}: field 'schedule' needs numeric 'psi_ref_m2' ({N_JOINTS} numbers) and "
            f"'s' ({n_d} rows of {N_JOINTS}); retrain or restore the file"
        ) from None
    if s_arr.shape != (n_d, N_JOINTS) or psi_ref.shape != (N_JOINTS,):
        raise ControllerError(
            f"{source}: field 'schedule': s has shape {s_arr.shape} and psi_ref_m2 "
            f"{psi_ref.shape}, expected ({n_d}, {N_JOINTS}) and ({N_JOINTS},); retrain or restore it"
        )
    if not (np.all(np.isfinite(s_arr)) and np.all(np.isfinite(psi_ref)) and np.all(psi_ref >= 0)):
        raise ControllerError(
            f"{source}: field 'schedule' has non-finite or negative values; retrain the controller"
        )
    bounds = _read_schedule_bounds(sched, source)
    return {"s": s_arr, "psi_ref": psi_ref, "psi_bounds": bounds, "feature": feature}


def _read_coupling(coupling: Any, source: str, version: int, n_d: int) -> np.ndarray | None:
    """The ``coupling`` block (version 3): ``(n_d, 6)`` finite, non-zero only for A2 and A3."""
    if coupling is None:
        return None
    _field_needs_version(source, "coupling", "coupling", version, FORMAT_VERSION_FEATURES)
    try:
        coupling = np.array(coupling, dtype=float)
    except (TypeError, ValueError):
        coupling = np.full(1, np.nan)
    if coupling.shape != (n_d, N_JOINTS) or not np.all(np.isfinite(coupling)) or np.any(
            coupling[:, np.asarray(COUPLED_PARTNER) < 0]):
        raise ControllerError(
            f"{source}: field 'coupling' must be null or {n_d} rows of {N_JOINTS} finite numbers, "
            "non-zero only for A2 and A3; retrain or restore the file")
    return coupling


def _read_static(static: Any, source: str, version: int) -> StaticCompensation | None:
    """The ``static`` block (version 4): :meth:`StaticCompensation.from_dict`."""
    if static is None:
        return None
    _field_needs_version(source, "static", "static compensation", version, FORMAT_VERSION_STATIC)
    try:
        return StaticCompensation.from_dict(static, source=source)
    except ValueError as exc:
        raise ControllerError(f"{exc}; retrain or restore the file") from None


def _read_elastic(elastic: Any, source: str, version: int) -> np.ndarray | None:
    """The ``elastic`` block (version 5): the gear compliance ``κ_e``, 6 finite numbers >= 0 rad/N·m."""
    if elastic is None:
        return None
    _field_needs_version(source, "elastic", "gear deflection", version, FORMAT_VERSION_ELASTIC)
    if not isinstance(elastic, Mapping) or elastic.get("model") != ELASTIC_MODEL:
        raise ControllerError(f"{source}: field 'elastic' must be null or an object with model "
                              f"{ELASTIC_MODEL!r} and gear_compliance_rad_per_nm; retrain the controller")
    try:
        kappa = np.array(elastic["gear_compliance_rad_per_nm"], dtype=float)
    except (KeyError, TypeError, ValueError):
        kappa = np.full(1, np.nan)
    if kappa.shape != (N_JOINTS,) or not np.all(np.isfinite(kappa)) or np.any(kappa < 0):
        raise ControllerError(f"{source}: field 'elastic.gear_compliance_rad_per_nm' must be {N_JOINTS} "
                              "finite numbers >= 0 (1/gear stiffness, rad/N·m); retrain or restore the file")
    return kappa


def _read_servo(servo: Any, source: str, version: int, cycle_s: Any) -> ServoModel | None:
    """The ``servo`` block (version 6): :meth:`ServoModel.from_dict`, at the controller's cycle."""
    if servo is None:
        return None
    _field_needs_version(source, "servo", "servo model", version, FORMAT_VERSION_SERVO)
    try:
        servo = ServoModel.from_dict(servo)
    except ServoModelError as exc:
        raise ControllerError(f"{source}: field {exc}; retrain or restore the file") from None
    if abs(servo.cycle_s - float(cycle_s)) > 1e-9:
        raise ControllerError(f"{source}: field 'servo.cycle_s' is {servo.cycle_s!r} but the controller's "
                              f"cycle_s is {cycle_s!r}; retrain or restore the file")
    return servo


def _read_extras(d: Mapping[str, Any], source: str) -> dict[str, dict[str, Any]]:
    """``trained_on`` and ``model_quality``: JSON objects (empty when absent)."""
    extras = {}
    for key in ("trained_on", "model_quality"):
        val = d.get(key, {})
        if not isinstance(val, Mapping):
            raise ControllerError(
                f"{source}: field {key!r} must be a JSON object, got {type(val).__name__}"
            )
        extras[key] = dict(val)
    return extras


def read_fields(d: Any, *, source: str = "controller", expect_cycle_s: float | None = None) -> dict[str, Any]:
    """Validate a controller document and return the keyword arguments of the controller.

    Parameters
    ----------
    d : mapping
        The document (see the module docstring).
    source : str
        Name used in error messages (the file name).
    expect_cycle_s : float, optional
        Refuse a controller trained at another cycle, s.

    Returns
    -------
    dict
        ``cycle_s, n_d, r, s, psi_ref, psi_bounds, feature, coupling, static,
        gear_compliance, servo, trained_on, model_quality`` of
        :class:`~flexpath.controller.feedforward.FeedforwardController`.

    Raises
    ------
    ControllerError
        Naming ``source``, the field and the fix; the fields are checked in
        the order header, sizes, ``r``, schedule, coupling, static, elastic,
        servo, ``trained_on`` / ``model_quality``.
    """
    version = _read_version(d, source)
    cycle_s, n_d = _read_sizes(d, source, expect_cycle_s)
    r = _read_r(d["r"], source, n_d)
    sched = _read_schedule(d.get("schedule"), source, version, n_d)
    coupling = _read_coupling(d.get("coupling"), source, version, n_d)
    static = _read_static(d.get("static"), source, version)
    kappa = _read_elastic(d.get("elastic"), source, version)
    servo = _read_servo(d.get("servo"), source, version, cycle_s)
    extras = _read_extras(d, source)
    return dict(cycle_s=float(cycle_s), n_d=n_d, r=r, s=sched["s"], psi_ref=sched["psi_ref"],
                psi_bounds=sched["psi_bounds"], feature=sched["feature"], coupling=coupling, static=static,
                gear_compliance=kappa, servo=servo, **extras)
