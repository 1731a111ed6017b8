"""Train an explicitly learned controller on the digital twin and check how it generalises.

Run it from anywhere (about 7 s on one core)::

    python examples/train_on_twin.py [OUT_DIR]

It trains on the ``reference`` path with tracker measurements (external mode),
saves the controller, and compares it with the standard controller on the
trained path, on the untrained ``circles`` path and on another robot of the
same type — the three headline cases of the paper's Table 1.
"""

from __future__ import annotations

import sys
from pathlib import Path

from flexpath.studies.compare import compare
from flexpath.training.settings import TrainSettings
from flexpath.studies.twin import train_twin


def main(out_dir: str = "flexpath-example") -> None:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    settings = TrainSettings(mode="external")  # the defaults; every field is documented
    result, path = train_twin("kr6", "reference", seed=0, settings=settings,
                              on_iteration=lambda it: print(f"iteration {it.iteration}: "
                                                            f"{it.error_rms_mm:.3f} mm rms"))
    ctrl_file = result.controller.save(out / "ctrl.json", overwrite=True)
    print(f"{ctrl_file}: {result.tracker_runs} tracker runs, {result.encoder_runs} encoder runs")
    print(f"{'robot':16} {'path':10} {'standard':>9} {'learned':>9} {'change':>7}   (desired−arm rms, mm)")
    for robot, p in (("kr6", "reference"), ("kr6", "circles"), ("kr6:variant=3", "reference")):
        c = compare(result.controller, robot, p, seed=1)
        print(f"{robot:16} {p:10} {c.standard.desired_arm.rms_mm:9.3f} {c.controller.desired_arm.rms_mm:9.3f} "
              f"{-100 * c.reduction['desired_arm']:6.0f} %")


if __name__ == "__main__":
    main(*sys.argv[1:2])
