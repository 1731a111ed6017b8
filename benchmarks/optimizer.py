"""Benchmark of Level 2 (optimal commands): O(N) banded solver vs dense and sparse.

``python -m benchmarks optimizer [--json FILE]``

The problems are "realistic" random ones (seeded): ``A_k`` a random 2 × 6
matrix (entries ~0.5 m/rad) varying smoothly with time, ``h`` a smooth
second-order-lag impulse response per joint (``n_s = 10`` taps summing to 1),
``e`` a smooth ~1 mm error; ``λ0 = 1e-4`` (σ_e = 0.1 mm, σ_Δq = 10 mrad),
``λ1 = 1e-2``.  For each ``N`` it measures

* time: best of ``--repeats`` runs (``time.perf_counter``) of the whole
  solver call (validation, assembly, factorisation); ``banded_cold_s`` is the
  first call in the process for that ``N`` (includes first-touch page faults of
  the fresh band array, which are expensive in a VM);
* memory, in a separate run: ``*_tracemalloc_mb`` is the tracemalloc peak, i.e.
  the peak of Python and numpy allocations during the call (numpy reports its
  data buffers to tracemalloc); it does *not* see memory allocated inside
  LAPACK/OpenBLAS or SuperLU (which uses plain ``malloc``).  ``*_rss_mb`` is
  the growth of the process's peak resident set during the call (Linux:
  ``VmHWM`` reset through ``/proc/self/clear_refs``), which does see them;
* the relative difference ``max|x − x_ref| / max|x_ref|`` of the banded
  solution against the dense one (where dense ran) and the sparse one.

Dense runs only up to ``--optimizer-dense-max-n`` (default 2000: its normal
matrix is ``(6N)²`` doubles = 1.2 GB and the run takes ~40 s on one core;
N = 5000 would need 7.2 GB and ~10 min).
"""

from __future__ import annotations

import argparse
import gc
import logging
import math
import time
import tracemalloc
from collections.abc import Callable

import numpy as np

from flexpath.conventions import CYCLE_S, N_JOINTS
from flexpath.method.optimize import dense_solve, solve_commands, sparse_solve

log = logging.getLogger(__name__)

SIZES = (500, 1000, 2000, 5000, 10000, 20000, 50000)
QUICK_SIZES = (500, 1000, 2000)
N_S = 10
P = 2
LAM0 = 1e-4
LAM1 = 1e-2
#: Repeat a solver only while its total time stays below this budget, s.
_REPEAT_BUDGET_S = 20.0

TARGETS = {
    "speedup_vs_dense_n2000_min": 100.0,
    "max_rel_diff_max": 1e-6,
    "n50000_s_max": 2.0,
    "scaling_exponent_max": 1.1,
}


def add_arguments(group: argparse._ArgumentGroup) -> None:
    group.add_argument(
        "--optimizer-sizes",
        type=lambda s: tuple(int(v) for v in s.split(",")),
        default=None,
        metavar="N,N,...",
        help=f"trajectory lengths (default {','.join(map(str, SIZES))}; --quick: "
        f"{','.join(map(str, QUICK_SIZES))})",
    )
    group.add_argument(
        "--optimizer-dense-max-n",
        type=int,
        default=None,
        metavar="N",
        help="largest N for the dense reference (default 2000, --quick: 1000; memory (6N)^2 doubles)",
    )
    group.add_argument("--optimizer-no-sparse", action="store_true", help="skip the scipy.sparse baseline")


def make_problem(
    n: int, *, rng: np.random.Generator, n_s: int = N_S, p: int = P
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A realistic random Level-2 problem.

    Returns
    -------
    A : (n, p, 6) ndarray
        Smooth ``Φ(k) J(k)``: constant part ~N(0, 0.5²) plus three sinusoids
        with periods 2–20 s, m/rad.
    h : (n_s, 6) ndarray
        ``h_i ∝ i exp(−i/τ_j)``, ``τ_j`` ~ U(1, 2.5) cycles, each column sums to 1.
    e : (n, p) ndarray
        Smooth error: four sinusoids with periods 0.3–3 s, ~1 mm, m.
    """
    t = np.arange(n) * CYCLE_S
    A = np.broadcast_to(rng.normal(0.0, 0.5, (p, N_JOINTS)), (n, p, N_JOINTS)).copy()
    for _ in range(3):
        period = rng.uniform(2.0, 20.0)
        amp = rng.normal(0.0, 0.15, (p, N_JOINTS))
        phase = rng.uniform(0.0, 2 * np.pi, (p, N_JOINTS))
        A += amp * np.sin(2 * np.pi * t[:, None, None] / period + phase)
    tau = rng.uniform(1.0, 2.5, N_JOINTS)
    i = np.arange(1, n_s + 1)[:, None]
    h = i * np.exp(-i / tau)
    h /= h.sum(axis=0)
    e = np.zeros((n, p))
    for _ in range(4):
        period = rng.uniform(0.3, 3.0)
        e += rng.normal(0.0, 0.5e-3, p) * np.sin(2 * np.pi * t[:, None] / period + rng.uniform(0, 2 * np.pi, p))
    return A, h, e


def _read_status_kb(field: str) -> int | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def _reset_peak_rss() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _measure_memory(fn: Callable[[], np.ndarray]) -> tuple[float, float | None]:
    """Peak memory of one call: (tracemalloc peak, peak-RSS growth), MB."""
    gc.collect()
    rss0 = _read_status_kb("VmRSS")
    have_rss = rss0 is not None and _reset_peak_rss()
    tracemalloc.start()
    try:
        fn()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    hwm = _read_status_kb("VmHWM") if have_rss else None
    rss_mb = (hwm - rss0) / 1024.0 if (hwm is not None and rss0 is not None) else None
    return peak / 2**20, rss_mb


def _time(fn: Callable[[], np.ndarray], repeats: int) -> tuple[float, float, np.ndarray]:
    """(best time, first time, result) of up to ``repeats`` calls, s."""
    times = []
    x = None
    while len(times) < repeats:
        gc.collect()
        t0 = time.perf_counter()
        x = fn()
        times.append(time.perf_counter() - t0)
        if sum(times) > _REPEAT_BUDGET_S:
            break
    return min(times), times[0], x


def _rel_diff(x: np.ndarray, ref: np.ndarray) -> float:
    return float(np.max(np.abs(x - ref)) / np.max(np.abs(ref)))


def run(args: argparse.Namespace) -> dict:
    """Run the benchmark; return the JSON-serialisable result (see module doc)."""
    sizes = getattr(args, "optimizer_sizes", None) or (QUICK_SIZES if args.quick else SIZES)
    dense_max_n = getattr(args, "optimizer_dense_max_n", None) or (1000 if args.quick else 2000)
    do_sparse = not getattr(args, "optimizer_no_sparse", False)
    repeats = args.repeats
    rng = np.random.default_rng(args.seed)
    rows = []
    for n in sizes:
        A, h, e = make_problem(n, rng=rng)
        opts = dict(lam0=LAM0, lam1=LAM1)
        row: dict = {"n": n, "unknowns": n * N_JOINTS}
        print(f"  N = {n:6d}: banded", end="", flush=True)
        best, first, xb = _time(lambda: solve_commands(A, h, e, **opts), max(repeats, 3))
        row["banded_s"] = best
        row["banded_cold_s"] = first
        row["banded_tracemalloc_mb"], row["banded_rss_mb"] = _measure_memory(
            lambda: solve_commands(A, h, e, **opts)
        )
        if do_sparse:
            print(", sparse", end="", flush=True)
            best, _, xs = _time(lambda: sparse_solve(A, h, e, **opts), repeats)
            row["sparse_s"] = best
            row["sparse_tracemalloc_mb"], row["sparse_rss_mb"] = _measure_memory(
                lambda: sparse_solve(A, h, e, **opts)
            )
            row["rel_diff_vs_sparse"] = _rel_diff(xb, xs)
            del xs
        if n <= dense_max_n:
            print(", dense", end="", flush=True)
            best, _, xd = _time(lambda: dense_solve(A, h, e, **opts), repeats)
            row["dense_s"] = best
            row["dense_tracemalloc_mb"], row["dense_rss_mb"] = _measure_memory(
                lambda: dense_solve(A, h, e, **opts)
            )
            row["rel_diff_vs_dense"] = _rel_diff(xb, xd)
            row["speedup_vs_dense"] = row["dense_s"] / row["banded_s"]
            del xd
        if do_sparse:
            row["speedup_vs_sparse"] = row["sparse_s"] / row["banded_s"]
        print(" done", flush=True)
        rows.append(row)

    result: dict = {
        "problem": {"p": P, "n_s": N_S, "lam0": LAM0, "lam1": LAM1, "seed": args.seed, "repeats": repeats},
        "rows": rows,
    }
    by_n = {r["n"]: r for r in rows}
    dense_rows = [r for r in rows if "dense_s" in r]
    result["speedup_vs_dense_n2000"] = by_n[2000].get("speedup_vs_dense") if 2000 in by_n else None
    if dense_rows:
        result["dense_largest_n"] = dense_rows[-1]["n"]
        result["speedup_vs_dense_largest_n"] = dense_rows[-1]["speedup_vs_dense"]
    diffs = [r[k] for r in rows for k in ("rel_diff_vs_dense", "rel_diff_vs_sparse") if k in r]
    result["max_rel_diff"] = max(diffs) if diffs else None
    result["max_rel_diff_vs_dense"] = max((r["rel_diff_vs_dense"] for r in dense_rows), default=None)
    # t ≈ c N^a, least squares in log-log over N ≥ 2000
    fit = [r for r in rows if r["n"] >= 2000]
    if len(fit) >= 2:
        slope = np.polyfit(np.log([r["n"] for r in fit]), np.log([r["banded_s"] for r in fit]), 1)[0]
        result["scaling_exponent"] = float(slope)
    else:
        result["scaling_exponent"] = None
    result["n50000_s"] = by_n[50000]["banded_s"] if 50000 in by_n else None
    result["n50000_cold_s"] = by_n[50000]["banded_cold_s"] if 50000 in by_n else None
    result["targets"] = dict(TARGETS)
    result["targets_met"] = _targets_met(result)
    return result


def _targets_met(result: dict) -> dict:
    def ok(value: float | None, test: Callable[[float], bool]) -> bool | None:
        return None if value is None else bool(test(value))

    return {
        "speedup_vs_dense_n2000": ok(
            result["speedup_vs_dense_n2000"], lambda v: v >= TARGETS["speedup_vs_dense_n2000_min"]
        ),
        "max_rel_diff": ok(result["max_rel_diff"], lambda v: v < TARGETS["max_rel_diff_max"]),
        "n50000_s": ok(result["n50000_s"], lambda v: v < TARGETS["n50000_s_max"]),
        "scaling_exponent": ok(result["scaling_exponent"], lambda v: v <= TARGETS["scaling_exponent_max"]),
    }


def _fmt(value: float | None, spec: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return format(value, spec)


def print_table(result: dict) -> None:
    """Print the rows and the headline figures."""
    pr = result["problem"]
    print(
        f"Level-2 optimizer, p = {pr['p']}, n_s = {pr['n_s']}, lam0 = {pr['lam0']:g}, "
        f"lam1 = {pr['lam1']:g}, best of {pr['repeats']} (banded: >= 3)"
    )
    header = (
        f"{'N':>6} {'banded s':>9} {'cold s':>8} {'sparse s':>9} {'dense s':>8} "
        f"{'x dense':>8} {'x sparse':>8} {'band MB':>8} {'band RSS':>8} {'sprs MB':>8} "
        f"{'sprs RSS':>8} {'dens MB':>8} {'diff dense':>10} {'diff sparse':>11}"
    )
    print(header)
    print("-" * len(header))
    for r in result["rows"]:
        print(
            f"{r['n']:>6} {_fmt(r['banded_s'], '9.4f')} {_fmt(r['banded_cold_s'], '8.4f')} "
            f"{_fmt(r.get('sparse_s'), '9.3f'):>9} {_fmt(r.get('dense_s'), '8.2f'):>8} "
            f"{_fmt(r.get('speedup_vs_dense'), '8.0f'):>8} {_fmt(r.get('speedup_vs_sparse'), '8.1f'):>8} "
            f"{_fmt(r['banded_tracemalloc_mb'], '8.1f')} {_fmt(r['banded_rss_mb'], '8.1f'):>8} "
            f"{_fmt(r.get('sparse_tracemalloc_mb'), '8.1f'):>8} {_fmt(r.get('sparse_rss_mb'), '8.1f'):>8} "
            f"{_fmt(r.get('dense_tracemalloc_mb'), '8.1f'):>8} "
            f"{_fmt(r.get('rel_diff_vs_dense'), '10.1e'):>10} {_fmt(r.get('rel_diff_vs_sparse'), '11.1e'):>11}"
        )
    print("MB = tracemalloc peak (numpy/Python allocations); RSS = peak resident-set growth, MB")
    met = result["targets_met"]
    print(
        f"speed-up vs dense at N=2000: {_fmt(result['speedup_vs_dense_n2000'], '.0f')} "
        f"(target >= 100: {met['speedup_vs_dense_n2000']}); at largest dense N="
        f"{result.get('dense_largest_n', '-')}: {_fmt(result.get('speedup_vs_dense_largest_n'), '.0f')}"
    )
    print(f"max relative difference: {_fmt(result['max_rel_diff'], '.2e')} (target < 1e-6: {met['max_rel_diff']})")
    print(
        f"scaling exponent (banded, N >= 2000): {_fmt(result['scaling_exponent'], '.3f')} "
        f"(target <= 1.1: {met['scaling_exponent']})"
    )
    print(
        f"N = 50000 banded: {_fmt(result['n50000_s'], '.3f')} s best, "
        f"{_fmt(result['n50000_cold_s'], '.3f')} s first call (target < 2 s: {met['n50000_s']})"
    )


if __name__ == "__main__":  # pragma: no cover - use python -m benchmarks optimizer
    raise SystemExit("run from the repo root: python -m benchmarks optimizer")
