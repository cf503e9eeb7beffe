"""Benchmark of the CoG-to-leg-angle allocations: convergence against IPOPT, and speed.

    python analysis/benchmark_allocation.py [--every K] [--random N] [--workers W]

Inputs (the loop solver's inputs, recorded as the closed loop sees them):

* **flights**: 10 s of Table 4's roll-active patterns 2, 5, 6, 7 and 8 with
  Table 3 gains and the NLP allocation; each sample's reference CoG with the
  angles it is warm-started from (the previous sample's references);
* **random references** over and beyond the reachable set (a box 1.3 times
  its reach), warm-started as in flight: each from the loop solver's own
  answer to the reference before;
* the same random references warm-started from random joint poses (not
  mirror-symmetric), the case the loop solver's Newton polish is for.

Each input is solved by the loop solver (compiled, as the loop runs it), by the
previous loop solver (Gauss-Newton, which options without the symmetric structure
still use) on the same inputs, and by IPOPT warm-started from the same angles (two phases, to 1e-12), and the
reference is classified inside or outside the reachable set by the exact
closed form of :mod:`lavctl.controllers.allocation.symmetric` and by IPOPT
(phase 1's distance under 1e-7 m). Printed per input set: the fraction of
samples whose CoG is within 1e-6 m of IPOPT's, the largest CoG difference, the
largest cost excess over IPOPT's on reachable samples (relative), and both
outside fractions.

Speed: each solve timed on its own (``time.perf_counter_ns`` around one call
through a ``Function.buffer``, about 0.2 us of call overhead included), median
and 99th percentile, against the previous loop solver (Gauss-Newton, 4
iterations, which the options without the symmetric structure still use) and
the rules in the same run; then 10 s of flight with each allocation.

A benchmark, not a test: nothing here asserts.
"""

from __future__ import annotations

import argparse
import multiprocessing
import time

import casadi as ca
import numpy as np

import lavctl
from lavctl import TABLE4, ClosedLoop, NlpAllocation, rule_allocation
from lavctl.codegen import compile_function
from lavctl.controllers.allocation import REACH_TOL_M, allocation_cost, cog_of
from lavctl.controllers.allocation.nlp import LOOP_ITERATIONS, LOOP_PASSES, _gauss_newton_iterations
from lavctl.controllers.allocation.symmetric import _feasible_interval

PATTERNS = (2, 5, 6, 7, 8)


def per_call_times(fun: ca.Function, columns: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Time one call per row of the columns; returns (times in s, first output per call)."""
    buf, evaluate = fun.buffer()
    n = columns[0].shape[0]
    # Own buffers: a row of a C-contiguous array would be a view, and filling it
    # would overwrite the caller's first row.
    args = [np.array(c[0], dtype=float, copy=True) for c in columns]
    out = np.zeros(fun.nnz_out(0))
    buf.set_res(0, memoryview(out))
    times, results = np.empty(n), np.empty((n, out.size))
    for k in range(n):
        for i, c in enumerate(columns):
            args[i][:] = c[k]
            buf.set_arg(i, memoryview(args[i]))
        t0 = time.perf_counter_ns()
        evaluate()
        times[k] = (time.perf_counter_ns() - t0) * 1e-9
        results[k] = out
    return times, results


def loop_functions(params, nlp):
    """The loop solver, the Gauss-Newton solver and the rules as compiled ``(g, theta_prev) -> theta``."""
    g, p = ca.SX.sym("g", 2), ca.SX.sym("prev", 8)
    fast = ca.Function("alloc_fast", [g, p], [nlp(params, g, ca.SX.zeros(8), p)[0]], {"cse": True})
    gn_theta, _ = _gauss_newton_iterations(params, nlp.setup, g, p, LOOP_ITERATIONS, passes=LOOP_PASSES)
    gn = ca.Function("alloc_gn", [g, p], [gn_theta], {"cse": True})
    rules = ca.Function("alloc_rule", [g, p], [rule_allocation(params, g, p)], {"cse": True})
    return {name: compile_function(f, flags=("-O3",))[0] for name, f in
            (("fast", fast), ("gauss-newton", gn), ("rules", rules))}


def _ipopt_worker(args):
    g, prev = args
    nlp = _WORKER["nlp"]
    out = []
    for gk, pk in zip(g, prev):
        r = nlp.solve(gk, pk, solver="ipopt")
        out.append(np.concatenate([r.theta.reshape(8), r.cog, [r.cost, float(r.reachable)]]))
    return np.array(out)


_WORKER: dict = {}


def _init_worker():
    _WORKER["nlp"] = NlpAllocation(lavctl.load_vehicle().params)


def ipopt_solutions(g: np.ndarray, prev: np.ndarray, workers: int) -> np.ndarray:
    """IPOPT, warm-started from ``prev``: rows of theta (8), cog (2), cost, reachable."""
    chunks = np.array_split(np.arange(g.shape[0]), max(1, 4 * workers))
    jobs = [(g[c], prev[c]) for c in chunks if c.size]
    with multiprocessing.get_context("fork").Pool(workers, initializer=_init_worker) as pool:
        return np.vstack(pool.map(_ipopt_worker, jobs))


def compare(nlp, geometry_inside, g, prev, theta, ref) -> dict:
    """Agreement figures of loop-solver angles ``theta`` with IPOPT's rows ``ref`` on inputs (g, prev)."""
    params, s = nlp.params, nlp.setup
    th = ca.SX.sym("th", 8)
    cog_map = ca.Function("cog", [th], [cog_of(params, th)]).map(g.shape[0])
    cog = np.asarray(cog_map(theta.T)).T
    d_cog = np.linalg.norm(cog - ref[:, 8:10], axis=1)
    reach = ref[:, 11] > 0.5
    w = (ca.DM(s.motion_weight), ca.DM(s.nominal_weight))
    cost = np.array([float(allocation_cost(ca.DM(t), ca.DM(p), s, weights=w)) for t, p in zip(theta, prev)])
    excess = (cost - ref[:, 10]) / np.maximum(ref[:, 10], 1e-12)
    return {
        "samples": g.shape[0],
        "within_1um": float(np.mean(d_cog < 1e-6)),
        "max_cog_diff_m": float(d_cog.max()),
        "max_cost_excess": float(excess[reach].max()) if reach.any() else 0.0,
        "cost_worse_1e-6": float(np.mean(excess[reach] > 1e-6)) if reach.any() else 0.0,
        "max_shortfall_m": float(np.max(np.linalg.norm(cog - g, axis=1) - np.linalg.norm(ref[:, 8:10] - g, axis=1))),
        "outside_ipopt": float(np.mean(~reach)),
        "outside_exact": float(np.mean(~geometry_inside)),
        "classes_disagree": float(np.mean(reach != geometry_inside)),
    }


def exact_inside(nlp, g: np.ndarray) -> np.ndarray:
    """Inside the reachable set by the closed form (the symmetric family's feasible interval)."""
    gs = ca.SX.sym("g", 2)
    lo, hi = _feasible_interval(nlp.geometry, gs)
    test = ca.Function("inside", [gs], [lo <= hi]).map(g.shape[0])
    return np.asarray(test(g.T)).ravel() > 0.5


def run(every: int, n_random: int, workers: int) -> dict:
    vehicle = lavctl.load_vehicle()
    params = vehicle.params
    nlp = NlpAllocation(params)
    funs = loop_functions(params, nlp)
    out: dict = {"method": nlp.method}

    inputs = {}
    loop = ClosedLoop(vehicle, allocation=nlp)
    for k in PATTERNS:
        f = loop.fly(np.radians(TABLE4[k]), 10.0)
        prev = np.vstack([f.theta[:1], f.theta_ref[:-1]])
        inputs[f"pattern {k}"] = (f.cog_ref, prev, f.theta_ref)

    rng = np.random.default_rng(0)
    reach_x = nlp.geometry.corner_x_m
    reach_y = nlp.geometry.arc_axes_m[1]
    g_rand = rng.uniform([-1.3 * reach_x, -1.3 * reach_y], [1.3 * reach_x, 1.3 * reach_y], size=(n_random, 2))
    # As in flight: each warm start is the loop solver's answer to the reference before.
    prev_chain = np.empty((n_random, 8))
    theta_chain = np.empty((n_random, 8))
    last = nlp.setup.nominal.copy()
    for k in range(n_random):
        prev_chain[k] = last
        _, answers = per_call_times(funs["fast"], [g_rand[k:k + 1], last[None, :]])
        theta_chain[k] = answers[0]
        last = answers[0]
    inputs["random, warm-started as in flight"] = (g_rand, prev_chain, theta_chain)
    s = nlp.setup
    prev_rand = rng.uniform(s.lo, s.hi, size=(n_random, s.lo.size)) @ s.transform.T
    _, theta_rand = per_call_times(funs["fast"], [g_rand, prev_rand])
    inputs["random, from random poses"] = (g_rand, prev_rand, theta_rand)

    out["agreement"], out["previous"] = {}, {}
    for name, (g, prev, theta) in inputs.items():
        pick = np.arange(0, g.shape[0], every if name.startswith("pattern") else 1)
        ref = ipopt_solutions(g[pick], prev[pick], workers)
        inside = exact_inside(nlp, g[pick])
        out["agreement"][name] = compare(nlp, inside, g[pick], prev[pick], theta[pick], ref)
        # The previous loop solver on the same inputs, against the same IPOPT solutions.
        _, theta_gn = per_call_times(funs["gauss-newton"], [g[pick], prev[pick]])
        out["previous"][name] = compare(nlp, inside, g[pick], prev[pick], theta_gn, ref)

    flight_g = np.vstack([inputs[f"pattern {k}"][0] for k in PATTERNS])
    flight_prev = np.vstack([inputs[f"pattern {k}"][1] for k in PATTERNS])
    out["times"] = {name: per_call_times(f, [flight_g, flight_prev])[0] for name, f in funs.items()}
    out["times_random"] = per_call_times(funs["fast"], [g_rand, prev_rand])[0]

    # Interleaved, best of 7 each: the machine's other load hits both alike.
    loops = {alloc: ClosedLoop(vehicle, allocation=alloc) for alloc in ("rule", "nlp")}
    flights = {alloc: np.inf for alloc in loops}
    for cl in loops.values():
        cl.fly(np.radians(TABLE4[2]), 1.0)  # load the library, warm the caches
    for _ in range(7):
        for alloc, cl in loops.items():
            t0 = time.perf_counter()
            cl.fly(np.radians(TABLE4[2]), 10.0)
            flights[alloc] = min(flights[alloc], time.perf_counter() - t0)
    out["flight_s"] = flights
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--every", type=int, default=4, help="IPOPT on every k-th flight sample (default 4)")
    parser.add_argument("--random", type=int, default=10_000, help="random references (default 10,000)")
    parser.add_argument("--workers", type=int, default=2, help="processes for the IPOPT solves")
    args = parser.parse_args()
    if args.every < 1 or args.random < 1 or args.workers < 1:
        parser.error("--every, --random and --workers must be positive integers")
    r = run(args.every, args.random, args.workers)
    print(f"loop solver: {r['method']} (default options)")
    print(f"{'input':<36}{'samples':>8}{'CoG <1um':>10}{'max dCoG':>11}{'cost excess':>12}"
          f"{'>1e-6':>7}{'short':>10}{'out IPOPT':>10}{'out exact':>10}{'disagree':>9}")
    for name, a in r["agreement"].items():
        for label, row in ((name, a), ("  previous solver (Gauss-Newton)", r["previous"][name])):
            print(f"{label:<36}{row['samples']:>8}{100 * row['within_1um']:>9.2f}%{row['max_cog_diff_m'] * 1e3:>9.1e}mm"
                  f"{row['max_cost_excess']:>12.1e}{100 * row['cost_worse_1e-6']:>6.2f}%"
                  f"{row['max_shortfall_m'] * 1e3:>8.1e}mm{100 * row['outside_ipopt']:>9.2f}%"
                  f"{100 * row['outside_exact']:>9.2f}%{100 * row['classes_disagree']:>8.2f}%")
    print("(cost excess: largest (cost - IPOPT's) / IPOPT's on reachable samples; >1e-6: share of them above 1e-6; "
          "short: largest extra distance from the reference beyond IPOPT's)")
    t = r["times"]
    base = np.median(t["gauss-newton"])
    print(f"\nper solve, {t['fast'].size} flight samples, compiled C:")
    print(f"{'allocation':<48}{'median [us]':>13}{'99th pct [us]':>15}{'vs GN':>8}")
    for label, key in (("loop solver (symmetric family, exact)", "fast"),
                       (f"Gauss-Newton, {LOOP_ITERATIONS} iterations (previous loop solver)", "gauss-newton"),
                       ("rules (Eqs. 15-17)", "rules")):
        print(f"{label:<48}{np.median(t[key]) * 1e6:>13.2f}{np.percentile(t[key], 99) * 1e6:>15.2f}"
              f"{np.median(t[key]) / base:>7.2f}x")
    tr = r["times_random"] * 1e6
    print(f"{'loop solver, random references from random poses':<48}{np.median(tr):>13.2f}"
          f"{np.percentile(tr, 99):>15.2f}")
    fl = r["flight_s"]
    print(f"\n10 s of flight (pattern 2), best of 7, interleaved: rules {fl['rule'] * 1e3:.1f} ms, "
          f"NLP {fl['nlp'] * 1e3:.1f} ms "
          f"({fl['nlp'] / fl['rule']:.2f}x the rules)")
    print(f"classification tolerance: IPOPT reachable when its phase-1 distance is under {REACH_TOL_M:g} m")


if __name__ == "__main__":
    main()
