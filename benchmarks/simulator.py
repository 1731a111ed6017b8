"""Speed of the 6-axis elastic twin: real-time factor, where the time goes, naive alternative.

``python -m benchmarks simulator [--json FILE] [--simulator-naive-cycles 25]``

Real-time factor (RTF) = simulated seconds / wall seconds, one core (BLAS
pinned to one thread by ``benchmarks/__init__``; the twin's loop is
single-threaded anyway), best of ``--repeats``; also against the CPU time of
the process (``RTF cpu``), which other load on a shared machine disturbs less:

* ``reference`` (6.7 s) at 12 ms — :meth:`TwinPlant.simulate` (the servo loop
  alone) and :meth:`TwinPlant.run` (plus the encoder and arm TCP of every
  cycle: what the learning code gets);
* the first 60 s of ``long`` planned at 12 ms and at 4 ms (``simulate``).
  At a 1 kHz servo rate both cycles step the same number of servo ticks per
  simulated second, so the RTF should barely depend on the cycle.

Profile (``reference``, 12 ms): a cProfile table of the top functions by own
and cumulative time.  cProfile only sees Python functions and builtin
functions: a Pinocchio call (Boost.Python) and a numpy ufunc do not appear as
functions of their own, their time is the own time of ``ElasticTwin.step``.
So the split of ``step`` is measured by isolation in the same process:
``pinocchio.aba`` and ``computeGeneralizedGravity`` are timed alone on the
states of the run (cost per call × the number of calls the loop makes), a
6-vector ufunc with ``out=`` is timed alone, and the rest of ``step`` (the
~40 small numpy operations per integration step and the interpreter) is what
remains.

Naive alternative: what a user would write with SciPy — the same controller
per servo tick (same equations, noise-free) and ``scipy.integrate.solve_ivp``
on the same coupled motor/link equations (Pinocchio ``aba`` for the link,
torque held over the tick), once with the default explicit ``RK45`` and once
with the stiff ``LSODA``.  Run for the first ``--simulator-naive-cycles``
cycles of ``reference`` (default 25 = 0.3 s; it is slow), against the twin on
the same commands with the noise switched off in both; the ratio of the RTFs
is the headline ``speedup_vs_solve_ivp``, and the largest difference of the
arm angles tells that both solve the same problem.
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import math
import pstats
import time
from collections.abc import Callable

import numpy as np

from flexpath.conventions import CYCLE_FAST_S, CYCLE_S, DEG_TO_RAD, N_JOINTS

TARGETS = {"real_time_factor_min": 20.0}
LONG_SLICE_S = 60.0
#: Repeat a measurement only while its total time stays below this budget, s.
_REPEAT_BUDGET_S = 30.0


def add_arguments(group: argparse._ArgumentGroup) -> None:
    group.add_argument("--simulator-naive-cycles", type=int, default=None, metavar="N",
                       help="cycles of the solve_ivp alternative (default 25, --quick 10; 0 = skip)")
    group.add_argument("--simulator-long-s", type=float, default=None, metavar="S",
                       help=f"seconds of 'long' to simulate at 12 and 4 ms (default {LONG_SLICE_S:g}, "
                            "--quick 10; up to 600)")
    group.add_argument("--simulator-profile-top", type=int, default=8, metavar="K",
                       help="rows of the profile tables (default 8)")


def _best(fn: Callable[[], object], repeats: int) -> tuple[float, float, object]:
    """(best wall time, best CPU time of this process, result) of up to ``repeats`` calls, s."""
    walls, cpus, out = [], [], None
    while len(walls) < repeats:
        gc.collect()
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        if sum(walls) > _REPEAT_BUDGET_S:
            break
    return min(walls), min(cpus), out


def _rtf_row(name: str, plant, q: np.ndarray, repeats: int, *, what: str = "simulate", path=None) -> dict:
    sim_s = q.shape[0] * plant.cycle_s
    if what == "simulate":
        wall, cpu, _ = _best(lambda: plant.simulate(q), repeats)
    else:
        wall, cpu, _ = _best(lambda: plant.run(path, q), repeats)
    return {"case": name, "call": what, "cycle_ms": plant.cycle_s * 1e3, "cycles": int(q.shape[0]),
            "sim_s": sim_s, "wall_s": wall, "cpu_s": cpu, "real_time_factor": sim_s / wall,
            "real_time_factor_cpu": sim_s / cpu if cpu > 0 else None,
            "us_per_servo_tick": wall / (sim_s * _servo_rate(plant)) * 1e6}


def _servo_rate(plant) -> float:
    return float(plant.params.section("controller")["servo_rate_hz"])


# --------------------------------------------------------------------------
# profile
# --------------------------------------------------------------------------


def _label(func: tuple[str, int, str]) -> str:
    file, line, name = func
    if file == "~":
        return name
    parts = file.replace("\\", "/").split("/")
    short = "/".join(parts[-2:]) if "flexpath" in parts else parts[-1]
    return f"{short}:{line}({name})"


def _profile(plant, q: np.ndarray, top: int) -> dict:
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    sim = plant.simulate(q)
    prof.disable()
    wall_profiled = time.perf_counter() - t0
    stats = pstats.Stats(prof)
    total = max(stats.total_tt, 1e-12)
    entries = []
    for func, (cc, nc, tt, ct, _callers) in stats.stats.items():
        entries.append({"function": _label(func), "calls": int(nc), "own_s": tt, "cum_s": ct,
                        "own_pct": 100 * tt / total, "cum_pct": 100 * ct / total})
    by_own = sorted(entries, key=lambda e: -e["own_s"])[:top]
    by_cum = sorted(entries, key=lambda e: -e["cum_s"])[:top]
    step = next((e for e in entries if e["function"].endswith("(step)")), None)
    return {"profiled_wall_s": wall_profiled, "profiled_total_s": total, "by_own": by_own, "by_cum": by_cum,
            "step_own_s": step["own_s"] if step else None, "step_calls": step["calls"] if step else None,
            "sim": sim}


def _per_call(fn: Callable[[int], object], n: int, repeats: int = 3) -> float:
    """Best mean time per call of ``fn(i)`` over ``n`` calls, s."""
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for i in range(n):
            fn(i)
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def _split(plant, sim, wall: float, cycles: int) -> dict:
    """Share of the plain (unprofiled) run in aba, gravity, numpy ops + interpreter."""
    import pinocchio as pin

    ctl = plant.params.section("controller")
    ticks = int(round(plant.cycle_s * float(ctl["servo_rate_hz"])))
    nsub = int(ctl["substeps"])
    n_aba = cycles * ticks * nsub
    n_grav = cycles * ticks
    pm, pd = plant.model.model, plant.model.data
    K = plant.params.arr("joints", "gear_stiffness")
    qa = np.ascontiguousarray(sim.q_arm)
    dqa = np.ascontiguousarray(np.gradient(sim.q_arm, plant.cycle_s, axis=0))
    tau = np.ascontiguousarray(K * (sim.theta - sim.q_arm))
    m = qa.shape[0]
    t_aba = _per_call(lambda i: pin.aba(pm, pd, qa[i % m], dqa[i % m], tau[i % m]), 20000)
    t_grav = _per_call(lambda i: pin.computeGeneralizedGravity(pm, pd, qa[i % m]), 20000)
    a, b, c = np.ones(N_JOINTS), np.full(N_JOINTS, 2.0), np.empty(N_JOINTS)
    t_ufunc = _per_call(lambda i: np.subtract(a, b, out=c), 50000)
    aba_s, grav_s = n_aba * t_aba, n_grav * t_grav
    rest_s = wall - aba_s - grav_s
    return {
        "aba_calls": n_aba, "aba_us_per_call": t_aba * 1e6, "aba_s": aba_s, "aba_pct": 100 * aba_s / wall,
        "gravity_calls": n_grav, "gravity_us_per_call": t_grav * 1e6, "gravity_s": grav_s,
        "gravity_pct": 100 * grav_s / wall,
        "numpy_and_python_s": rest_s, "numpy_and_python_pct": 100 * rest_s / wall,
        "ufunc_6vec_us": t_ufunc * 1e6,
        # what the remainder would be in 6-vector ufunc calls per integration step
        "ufunc_equivalents_per_step": rest_s / t_ufunc / n_aba,
        "wall_s": wall,
    }


# --------------------------------------------------------------------------
# naive alternative: solve_ivp per servo tick
# --------------------------------------------------------------------------


def _noise_free(robot: str = "kr6"):
    from flexpath.robot.params import load_robot

    p = load_robot(robot)
    return p.updated({"noise": {"disturbance_torque": [0.0] * N_JOINTS, "encoder_noise_counts": 0.0}},
                     name=p.name + ":noise-free")


def _naive_simulate(params, model, q_command: np.ndarray, cycle_s: float, *, method: str) -> tuple[np.ndarray, dict]:
    """The twin's controller per tick + ``solve_ivp`` on the coupled equations; arm angles at t_k.

    Same equations as :mod:`flexpath.robot.simulate` (noise-free): encoder
    quantisation, linear fine interpolation, P position loop, PI velocity
    loop with torque limit and anti-windup, A2 balancer held over the tick;
    link ``q̈ = aba(q, q̇, τ_s + τ_b)``, motor ``B θ̈ = τ_m − τ_s − F_c tanh(θ̇/ε) − F_v θ̇``.
    """
    import pinocchio as pin
    from scipy.integrate import solve_ivp

    from flexpath.robot.simulate import FRICTION_EPS, ElasticTwin

    twin = ElasticTwin(params, model, cycle_s, rng=np.random.default_rng(0))
    if twin.cubic:
        raise RuntimeError("the naive alternative implements linear fine interpolation only")
    twin.reset(q_command[0])
    B = params.arr("joints", "motor_inertia")
    K, D, Fc, Fv, Kp, wi, Bwv, tau_max = twin.K, twin.D, twin.Fc, twin.Fv, twin.Kp, twin.wi, twin.Bwv, twin.tau_max
    offset, res, beta, dt, f_s = twin.offset, twin.res, twin.beta, twin.dt, twin.f_s
    pm, pd = model.model, model.data
    theta, dtheta, q, dq = twin.theta.copy(), twin.dtheta.copy(), twin.q.copy(), twin.dq.copy()
    integ, meas_prev, cmd_prev = twin.integ.copy(), twin.meas_prev.copy(), q_command[0].copy()
    out = np.empty((q_command.shape[0], N_JOINTS))
    n_rhs = 0

    def rhs(_t, y, tau_m, tau_b):
        nonlocal n_rhs
        n_rhs += 1
        th, q_, dth, dq_ = y[:6], y[6:12], y[12:18], y[18:]
        # τ_s = K (θ − q) + D (θ̇ − q̇)
        tau_s = K * (th - q_) + D * (dth - dq_)
        tau_l = tau_s.copy()
        tau_l[1] += tau_b
        ddq = pin.aba(pm, pd, q_, dq_, tau_l)
        # B θ̈ = τ_m − τ_s − F_c tanh(θ̇/ε) − F_v θ̇
        ddth = (tau_m - tau_s - Fc * np.tanh(dth / FRICTION_EPS) - Fv * dth) / B
        return np.concatenate([dth, dq_, ddth, ddq])

    for k in range(q_command.shape[0]):
        out[k] = q
        for j in range(twin.ticks):
            # fine interpolation, encoder, P loop, PI loop, torque limit (anti-windup)
            ref = cmd_prev + (j + 1) / twin.ticks * (q_command[k] - cmd_prev)
            meas = np.rint((theta + offset) / res) * res
            vel = (meas - meas_prev) * f_s
            meas_prev = meas
            e_v = Kp * (ref - meas) - vel
            integ = integ + e_v * dt
            tau = Bwv * (e_v + wi * integ)
            sat = np.abs(tau) > tau_max
            if sat.any():
                integ = integ - np.where(sat, e_v * dt, 0.0)
                tau = np.clip(tau, -tau_max, tau_max)
            tau_b = beta * pin.computeGeneralizedGravity(pm, pd, q)[1]
            sol = solve_ivp(rhs, (0.0, dt), np.concatenate([theta, q, dtheta, dq]), method=method,
                            args=(tau, tau_b), rtol=1e-6, atol=1e-9)
            if not sol.success:
                raise RuntimeError(f"solve_ivp ({method}) failed at cycle {k}: {sol.message}")
            y = sol.y[:, -1]
            theta, q, dtheta, dq = y[:6].copy(), y[6:12].copy(), y[12:18].copy(), y[18:].copy()
        cmd_prev = q_command[k].copy()
    return out, {"rhs_calls": n_rhs}


def _naive(n_cycles: int, repeats: int) -> dict:
    from flexpath.paths import load_path
    from flexpath.robot.twin import TwinPlant

    params = _noise_free()
    plant = TwinPlant(params, cycle_s=CYCLE_S, seed=0)
    path = load_path("reference", plant.nominal_model)
    # start where the path starts to move (plus one cycle of rest), not in the standstill before it
    moving = np.nonzero(np.any(np.abs(np.diff(path.q, axis=0)) > 0, axis=1))[0]
    k0 = max(int(moving[0]) - 1, 0) if moving.size else 0
    q = path.q[k0:k0 + n_cycles]
    sim_s = q.shape[0] * CYCLE_S
    wall_twin, _, sim = _best(lambda: plant.simulate(q), max(repeats, 3))
    rows = [{"method": "flexpath ElasticTwin (semi-implicit Euler, 2 substeps/tick)", "wall_s": wall_twin,
             "real_time_factor": sim_s / wall_twin, "max_arm_diff_urad": 0.0, "max_tcp_diff_mm": 0.0}]
    x_twin = plant.model.fk_many(sim.q_arm)
    for method in ("RK45", "LSODA"):
        t0 = time.perf_counter()
        q_arm, info = _naive_simulate(params, plant.model, q, CYCLE_S, method=method)
        wall = time.perf_counter() - t0
        diff = np.abs(q_arm - sim.q_arm).max()
        dx = np.linalg.norm(plant.model.fk_many(q_arm) - x_twin, axis=1).max()
        rows.append({"method": f"scipy solve_ivp {method} per servo tick", "wall_s": wall,
                     "real_time_factor": sim_s / wall, "rhs_calls": info["rhs_calls"],
                     "max_arm_diff_urad": float(diff) * 1e6, "max_tcp_diff_mm": float(dx) * 1e3})
    best_naive = max(rows[1:], key=lambda r: r["real_time_factor"])
    return {"cycles": int(q.shape[0]), "start_cycle": k0, "sim_s": sim_s, "rows": rows,
            "speedup_vs_solve_ivp": rows[0]["real_time_factor"] / best_naive["real_time_factor"],
            "fastest_solve_ivp": best_naive["method"],
            "path_moved_deg": float(np.abs(q[-1] - q[0]).max() / DEG_TO_RAD)}


# --------------------------------------------------------------------------


def run(args: argparse.Namespace) -> dict:
    """Run the benchmark; return the JSON-serialisable result (see module doc)."""
    from flexpath.paths import load_path
    from flexpath.robot.twin import TwinPlant

    quick = args.quick
    repeats = args.repeats
    naive_cycles = getattr(args, "simulator_naive_cycles", None)
    naive_cycles = (10 if quick else 25) if naive_cycles is None else naive_cycles
    long_s = getattr(args, "simulator_long_s", None) or (10.0 if quick else LONG_SLICE_S)
    top = getattr(args, "simulator_profile_top", 8)

    plant = TwinPlant("kr6", cycle_s=CYCLE_S, seed=args.seed)
    ref = load_path("reference", plant.nominal_model)
    plant.simulate(ref.q[:50])  # warm-up (imports, first-touch)
    rows = [_rtf_row("reference", plant, ref.q, repeats),
            _rtf_row("reference", plant, ref.q, repeats, what="run", path=ref)]
    print("  reference done", flush=True)
    plan_s = {}
    for cycle in (CYCLE_S, CYCLE_FAST_S):
        p = TwinPlant("kr6", cycle_s=cycle, seed=args.seed)
        t0 = time.perf_counter()
        long = load_path("long", p.nominal_model, cycle_s=cycle)
        plan_s[f"{cycle * 1e3:g}ms"] = time.perf_counter() - t0
        n = int(round(min(long_s, long.n * cycle) / cycle))
        rows.append(_rtf_row(f"long[0:{n * cycle:g} s]", p, long.q[:n], repeats))
        print(f"  long at {cycle * 1e3:g} ms done", flush=True)

    prof = _profile(plant, ref.q, top)
    wall_plain = rows[0]["wall_s"]
    split = _split(plant, prof.pop("sim"), wall_plain, ref.n)
    print("  profile done", flush=True)

    result: dict = {
        "real_time_factor": rows[0]["real_time_factor"],
        "real_time_factor_run": rows[1]["real_time_factor"],
        "real_time_factor_long_12ms": rows[2]["real_time_factor"],
        "real_time_factor_long_4ms": rows[3]["real_time_factor"],
        "real_time_factor_cpu": rows[0]["real_time_factor_cpu"],
        "rows": rows,
        "long_planning_s": plan_s,
        "profile": prof,
        "split": split,
    }
    if naive_cycles > 0:
        result["naive"] = _naive(naive_cycles, repeats)
        result["speedup_vs_solve_ivp"] = result["naive"]["speedup_vs_solve_ivp"]
        print("  naive alternative done", flush=True)
    else:
        result["naive"] = None
        result["speedup_vs_solve_ivp"] = None
    result["targets"] = dict(TARGETS)
    rtf_min = TARGETS["real_time_factor_min"]
    result["targets_met"] = {"real_time_factor": bool(result["real_time_factor"] >= rtf_min),
                             "real_time_factor_cpu": bool((result["real_time_factor_cpu"] or 0.0) >= rtf_min)}
    return result


def _fmt(value: float | None, spec: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return format(value, spec)


def print_table(result: dict) -> None:
    """Print the RTF rows, the profile and the naive comparison."""
    print("Real-time factor of the elastic twin (simulated s / wall s, one core, best of repeats)")
    header = (f"{'case':<18} {'call':<9} {'cycle':>6} {'cycles':>7} {'sim s':>7} {'wall s':>8} {'RTF':>6} "
              f"{'CPU s':>7} {'RTF cpu':>7} {'us/tick':>8}")
    print(header)
    print("-" * len(header))
    for r in result["rows"]:
        print(f"{r['case']:<18} {r['call']:<9} {r['cycle_ms']:>4g}ms {r['cycles']:>7} {r['sim_s']:>7.1f} "
              f"{r['wall_s']:>8.3f} {r['real_time_factor']:>6.1f} {r['cpu_s']:>7.3f} "
              f"{_fmt(r['real_time_factor_cpu'], '7.1f')} {r['us_per_servo_tick']:>8.1f}")
    print("RTF = simulated s / wall s; RTF cpu = simulated s / CPU s of this process (less sensitive to other "
          "load on a shared machine); us/tick = wall per 1 ms servo tick")
    met = result["targets_met"]
    print(f"target RTF >= {TARGETS['real_time_factor_min']:g} on reference: wall {met['real_time_factor']}, "
          f"CPU {met['real_time_factor_cpu']}")

    prof = result["profile"]
    print(f"\ncProfile of simulate(reference): {prof['profiled_total_s']:.3f} s under the profiler")
    for key, title in (("by_own", "own time"), ("by_cum", "cumulative time")):
        print(f"  top by {title}:")
        print(f"  {'function':<52} {'calls':>7} {'own s':>7} {'own %':>6} {'cum s':>7} {'cum %':>6}")
        for e in prof[key]:
            print(f"  {e['function'][:52]:<52} {e['calls']:>7} {e['own_s']:>7.3f} {e['own_pct']:>6.1f} "
                  f"{e['cum_s']:>7.3f} {e['cum_pct']:>6.1f}")
    s = result["split"]
    print("  (cProfile cannot see inside step(): Pinocchio and numpy ufunc calls are its own time)")
    print(f"\nWhere the time of simulate(reference) goes ({s['wall_s']:.3f} s unprofiled; isolated per-call timings):")
    print(f"  {'part':<40} {'calls':>8} {'us/call':>8} {'s':>7} {'%':>6}")
    print(f"  {'pinocchio.aba':<40} {s['aba_calls']:>8} {s['aba_us_per_call']:>8.2f} {s['aba_s']:>7.3f} "
          f"{s['aba_pct']:>6.1f}")
    print(f"  {'pinocchio.computeGeneralizedGravity':<40} {s['gravity_calls']:>8} {s['gravity_us_per_call']:>8.2f} "
          f"{s['gravity_s']:>7.3f} {s['gravity_pct']:>6.1f}")
    print(f"  {'numpy 6-vector ops + Python loop (rest)':<40} {'':>8} {'':>8} {s['numpy_and_python_s']:>7.3f} "
          f"{s['numpy_and_python_pct']:>6.1f}")
    print(f"  a 6-vector ufunc with out= costs {s['ufunc_6vec_us']:.2f} us: the rest is "
          f"~{s['ufunc_equivalents_per_step']:.0f} such calls per integration step")

    nv = result.get("naive")
    if nv:
        print(f"\nNaive alternative: {nv['cycles']} cycles of reference from cycle {nv['start_cycle']} "
              f"({nv['sim_s']:.2f} s simulated, noise off in both)")
        print(f"  {'method':<60} {'wall s':>8} {'RTF':>8} {'max arm diff urad':>18} {'max TCP diff mm':>16}")
        for r in nv["rows"]:
            print(f"  {r['method']:<60} {r['wall_s']:>8.3f} {r['real_time_factor']:>8.2f} "
                  f"{r['max_arm_diff_urad']:>18.2f} {r['max_tcp_diff_mm']:>16.4f}")
        print(f"  speed-up of the twin over the fastest solve_ivp ({nv['fastest_solve_ivp']}): "
              f"{nv['speedup_vs_solve_ivp']:.0f}x")


if __name__ == "__main__":  # pragma: no cover - use python -m benchmarks simulator
    raise SystemExit("run from the repo root: python -m benchmarks simulator")
