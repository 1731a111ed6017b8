"""The outputs that a refactoring must leave bit-identical, and the command that records them.

``python tests/golden/produce.py --write`` runs a fixed set of commands (the quick demo, a
training in internal mode on another unit, an export with excitation, a path-mode refinement)
with fixed seeds and stores their outputs under ``tests/golden/data/``; ``test_golden.py``
runs them again and compares. Only fields that record *when* or *how long* are left out
(``VOLATILE``); every number the method computes is compared exactly.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import sys
from pathlib import Path

from flexpath.cli.main import main

HERE = Path(__file__).resolve().parent
DATA = HERE / "data"

#: keys whose values are wall-clock times or durations, not results
VOLATILE = frozenset({"created", "elapsed_s", "seconds", "duration_s", "wall_s", "time_s",
                      # the hash of a file that holds its creation time (the file itself is compared)
                      "sha256"})

#: (name, argv) in the order they run; ``{out}`` is the output directory
COMMANDS: tuple[tuple[str, list[str]], ...] = (
    ("demo", ["demo", "--out", "{out}/demo", "--quick", "--seed", "0"]),
    ("train-internal", ["train", "--robot", "kr6:variant=3", "--path", "corners", "--mode", "internal",
                        "--max-iterations", "2", "--seed", "1", "--out", "{out}/internal.json"]),
    ("export", ["export", "--controller", "{out}/demo/controller-explicit.json", "--path", "circles",
                "--excitation", "--seed", "2", "--out", "{out}/commands.csv"]),
    ("refine", ["refine", "--path", "vertical_circle", "--controller", "{out}/demo/controller-explicit.json",
                "--max-encoder-runs", "1", "--seed", "3", "--out", "{out}/refined.json"]),
)

#: The file loop of ``examples/file_loop.sh`` (one round), run inside ``{out}/files`` with
#: relative names as a user types them: every step of the cell workflow (export, the twin
#: playing the cell, calibrate, import, train by records, evaluate).
FILE_LOOP: tuple[tuple[str, list[str]], ...] = (
    ("export-cal", ["export", "--standard", "--path", "calibration", "--out", "cal.csv"]),
    ("cell-cal", ["simulate", "--commands", "cal.csv", "--robot", "kr6", "--seed", "11",
                  "--out-joints", "cal_joints.csv", "--out-tracker", "cal_tracker.csv"]),
    ("calibrate", ["calibrate", "--tracker", "cal_tracker.csv", "--joints", "cal_joints.csv", "--out", "tracker.toml"]),
    ("export-0", ["export", "--standard", "--path", "reference", "--excitation", "--out", "c0.csv"]),
    ("cell-0", ["simulate", "--commands", "c0.csv", "--robot", "kr6", "--seed", "11",
                "--out-joints", "j0.csv", "--out-tracker", "t0.csv"]),
    ("import-0", ["import", "--commands", "c0.csv", "--joints", "j0.csv", "--tracker", "t0.csv",
                  "--calibration", "tracker.toml", "--out", "run0.h5"]),
    ("train-1", ["train", "--records", "run0.h5", "--mode", "external", "--calibration", "tracker.toml",
                 "--out", "ctrl1.json"]),
    ("export-1", ["export", "--controller", "ctrl1.json", "--path", "reference", "--out", "c1.csv"]),
    ("cell-1", ["simulate", "--commands", "c1.csv", "--robot", "kr6", "--seed", "11", "--out-joints", "j1.csv"]),
    ("import-1", ["import", "--commands", "c1.csv", "--joints", "j1.csv", "--out", "run1.h5"]),
    ("train-2", ["train", "--records", "run0.h5", "run1.h5", "--mode", "external", "--calibration",
                 "tracker.toml", "--out", "ctrl2.json"]),
    ("evaluate", ["evaluate", "--controller", "ctrl2.json", "--robot", "kr6", "--path", "reference",
                  "--seed", "5", "--json", "evaluate.json"]),
)

#: the files compared, relative to the output directory
FILES = ("demo/results.json", "demo/controller-universal.json", "demo/controller-explicit.json",
         "demo/controller-explicit-circles.json", "internal.json", "commands.csv", "commands.meta.json",
         "refined.json", "files/tracker.toml", "files/j0.csv", "files/t0.csv", "files/ctrl1.json", "files/c1.csv",
         "files/ctrl2.json", "files/evaluate.json")


def strip_volatile(x):
    """``x`` without the keys of :data:`VOLATILE`, at any depth."""
    if isinstance(x, dict):
        return {k: strip_volatile(v) for k, v in x.items() if k not in VOLATILE}
    if isinstance(x, list):
        return [strip_volatile(v) for v in x]
    return x


def canonical(path: Path) -> str:
    """The file's content as compared: JSON re-dumped and TOML without volatile keys, CSV as written."""
    if path.suffix == ".json":
        return json.dumps(strip_volatile(json.loads(path.read_text(encoding="utf-8"))), indent=1,
                          sort_keys=True, ensure_ascii=False) + "\n"
    text = path.read_text(encoding="utf-8")
    if path.suffix == ".toml":
        text = "".join(line for line in text.splitlines(keepends=True) if line.split("=")[0].strip() not in VOLATILE)
    return text


def produce(out: Path) -> dict[str, str]:
    """Run :data:`COMMANDS` into ``out``; return ``{file: canonical content}``."""
    out.mkdir(parents=True, exist_ok=True)
    for name, argv in COMMANDS:
        code = main([a.format(out=out) for a in argv])
        if code != 0:
            raise RuntimeError(f"golden command {name!r} exited {code}")
    (out / "files").mkdir(exist_ok=True)
    with contextlib.chdir(out / "files"):
        for name, argv in FILE_LOOP:
            code = main(argv)
            if code != 0:
                raise RuntimeError(f"golden command {name!r} (file loop) exited {code}")
    return {f: canonical(out / f) for f in FILES}


def versions() -> dict[str, str]:
    """The numerical libraries the outputs were computed with: bit-identity is promised only for the same ones."""
    import numpy, pinocchio, scipy  # noqa: E401 - only to read their versions
    return {"numpy": numpy.__version__, "scipy": scipy.__version__, "pinocchio": pinocchio.__version__,
            "python": sys.version.split()[0]}


def sha256(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--write", action="store_true", help="store the outputs as the new reference")
    ap.add_argument("--work", type=Path, default=Path("golden-work"), help="scratch directory")
    args = ap.parse_args()
    if args.work.exists():
        sys.exit(f"{args.work} exists; remove it or name another --work")
    got = produce(args.work)
    if args.write:
        DATA.mkdir(exist_ok=True)
        for f, text in got.items():
            (DATA / f.replace("/", "__")).write_text(text, encoding="utf-8")
        (DATA / "versions.json").write_text(json.dumps(versions(), indent=1) + "\n", encoding="utf-8")
    for f, text in got.items():
        print(sha256(text), f)
