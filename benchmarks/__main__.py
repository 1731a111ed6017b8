"""Entry point: ``python -m benchmarks [NAME ...] [--json FILE] [--quick]``.

Run from the repository root.  Without names every registered benchmark runs.

Adding a benchmark is one line in :data:`REGISTRY`: ``NAME -> module path``.
The module provides

* ``run(args) -> dict`` — does the measurements, returns a JSON-serialisable
  dict (put the headline figures at its top level and the table under
  ``"rows"``);
* ``print_table(result) -> None`` — prints ``result`` for a human;
* optionally ``add_arguments(parser)`` — its own options, spelled
  ``--NAME-...`` so that they cannot clash with another benchmark's.

``args`` is the parsed :class:`argparse.Namespace` holding the common options
(``quick``, ``repeats``, ``seed``) and every benchmark's own.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path
from types import ModuleType

from . import environment

#: Benchmark name -> module (imported lazily, only when selected or for options).
REGISTRY: dict[str, str] = {
    "optimizer": "benchmarks.optimizer",
    "rsi_latency": "benchmarks.rsi_latency",
    "simulator": "benchmarks.simulator",
    "ilc_baseline": "benchmarks.learning",
    "training": "benchmarks.training",
    "generalisation": "benchmarks.generalisation",
    "floor": "benchmarks.floor",
    "vibration": "benchmarks.vibration",
    "ablation": "benchmarks.ablation",
    "rsi_recovery": "benchmarks.rsi_recovery",
    "urdf_robots": "benchmarks.urdf_robots",
    "model_fit": "benchmarks.model_fit",
    "robustness": "benchmarks.robustness",
    "shrink": "benchmarks.shrink",
}

#: Top-level JSON key reserved for the environment description.
_ENV_KEY = "environment"


def _load(name: str) -> ModuleType:
    return importlib.import_module(REGISTRY[name])


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks",
        description="Run flexpath benchmarks (BLAS pinned to one thread).",
    )
    parser.add_argument(
        "names",
        nargs="*",
        metavar="NAME",
        help=f"benchmarks to run (default: all): {', '.join(REGISTRY)}",
    )
    parser.add_argument("--json", type=Path, metavar="FILE", help="write all results to FILE as JSON")
    parser.add_argument("--quick", action="store_true", help="small sizes only (smoke run)")
    parser.add_argument("--repeats", type=int, default=3, help="timing repeats, best is kept (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random problems (default 0)")
    for name in REGISTRY:
        module = _load(name)
        add = getattr(module, "add_arguments", None)
        if add is not None:
            add(parser.add_argument_group(name))
    return parser


def _write_json_atomic(path: Path, data: dict) -> None:
    from flexpath.io import atomic_write_text

    path = path.resolve()
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=False) + "\n", overwrite=True)


def main(argv: list[str] | None = None) -> int:
    if _ENV_KEY in REGISTRY:
        raise RuntimeError(f"benchmark name {_ENV_KEY!r} is reserved for the environment record")
    parser = build_parser()
    args = parser.parse_args(argv)
    unknown = [n for n in args.names if n not in REGISTRY]
    if unknown:
        parser.error(f"unknown benchmark(s) {unknown}; choose from {list(REGISTRY)}")
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    names = args.names or list(REGISTRY)
    results: dict = {_ENV_KEY: environment()}
    for name in names:
        print(f"== {name} ==", flush=True)
        module = _load(name)
        result = module.run(args)
        module.print_table(result)
        results[name] = result
    if args.json is not None:
        _write_json_atomic(args.json, results)
        print(f"results written to {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
