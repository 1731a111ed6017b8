"""Compare a learned controller with the standard controller on the twin (or the MuJoCo cell):
``flexpath evaluate --controller ctrl.json --robot kr6:variant=3 --path circles [--engine mujoco]``."""

from __future__ import annotations

import argparse

from rich.table import Table

from flexpath.cli._common import PATH_SPEC_HELP, add_json_arg, add_payload_arg, console, with_payload_spec, write_json
from flexpath.controller.files import load_controller
from flexpath.evaluate.metrics import BAND_SPLIT_HZ as SPLIT_HZ
from flexpath.evaluate.metrics import band_split
from flexpath.robot.params import load_robot
from flexpath.studies.compare import PLANTS, compare
from flexpath.studies.geometry import geometry_floor


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--controller", required=True, metavar="CTRL.json", help="controller file (flexpath train) or path commands (flexpath refine)")
    p.add_argument("--robot", default="kr6", help="robot spec of the twin (default kr6)")
    p.add_argument("--path", required=True, help=PATH_SPEC_HELP)
    p.add_argument("--seed", type=int, default=0, help="seed of the twin's scatter (default 0)")
    p.add_argument("--engine", choices=sorted(PLANTS), default="twin",
                   help="the plant both run on: the digital twin (default) or 'mujoco', the independent cell with "
                        "its own gears and servo (needs pip install -e '.[mujoco]')")
    add_payload_arg(p)
    p.add_argument("--correction-limit-deg", type=float, default=None,
                   help="refuse commands that correct any axis by more than this, deg, on every joint (default: "
                        "the robot's own per joint, 5° on the KR6; see flexpath robot check)")
    p.add_argument("--unit-calibration", metavar="TRACKER.toml|twin",
                   help="run the controller with the static compensation of this unit's own calibration (flexpath "
                        "calibrate on the unit; 'twin': the twin unit measures its calibration poses first)")
    add_json_arg(p)


def run(args: argparse.Namespace) -> int:
    ctrl = load_controller(args.controller)
    cmp_ = compare(ctrl, with_payload_spec(args.robot, args.payload), args.path, seed=args.seed, correction_limit_deg=args.correction_limit_deg,
                   unit_calibration=args.unit_calibration, keep_records=True, engine=args.engine)
    out = cmp_.to_dict()
    # desired−arm below and above the split: the slow error and the arm's vibration
    out["band_split"] = {"split_hz": SPLIT_HZ}
    for name, rec in (("standard", cmp_.standard_record), ("controller", cmp_.controller_record)):
        low, high = band_split(rec, cutoff_hz=SPLIT_HZ)
        out["band_split"][name] = {"below_rms_mm": low.rms_mm, "above_rms_mm": high.rms_mm}
    # another unit of the type: its own geometry bounds what the type's controller can show on it
    params = load_robot(args.robot)
    floor = None if params.nominal() is params or args.engine != "twin" else geometry_floor(params, args.path,
                                                                   cycle_s=cmp_.standard_record.cycle_s)
    if floor is not None and floor.rms_mm > 0:
        out["geometry_floor"] = {**floor.to_dict(),
                                 "reduction_bound": 1.0 - floor.rms_mm / out["standard"]["desired_arm"]["rms_mm"]}
    if args.json != "-":
        engine = "" if args.engine == "twin" else f" ({args.engine})"
        table = Table(title=f"{cmp_.path} on {cmp_.robot}{engine}: standard vs {args.controller}")
        for col in ("path difference", "standard rms", "max", "controller rms", "max", "reduction"):
            table.add_column(col, justify="right")
        for key in ("desired_motor", "motor_arm", "desired_arm"):
            s, c = out["standard"][key], out["controller"][key]
            table.add_row(key.replace("_", "−"), f"{s['rms_mm']:.3f}", f"{s['max_mm']:.3f}",
                          f"{c['rms_mm']:.3f}", f"{c['max_mm']:.3f}", f"{-100 * out['reduction'][key]:+.0f} %")
        console.print(table)
        b = out["band_split"]
        console.print(f"desired−arm rms below / above {SPLIT_HZ:g} Hz (slow error / vibration): standard "
                      f"{b['standard']['below_rms_mm']:.3f} / {b['standard']['above_rms_mm']:.3f} mm, controller "
                      f"{b['controller']['below_rms_mm']:.3f} / {b['controller']['above_rms_mm']:.3f} mm")
        if "geometry_floor" in out and not args.unit_calibration:
            g = out["geometry_floor"]
            console.print(f"{cmp_.robot}'s own link lengths and encoder zeros alone leave {g['rms_mm']:.3f} mm rms "
                          f"here under any controller of its type (whose own error adds to it): about "
                          f"{-100 * g['reduction_bound']:+.0f} % at best without the unit's own calibration "
                          "(--unit-calibration)")
    write_json(args.json, out)
    return 0
