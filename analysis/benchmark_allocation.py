"""Benchmark of the CoG-to-leg-angle allocations.

    python analysis/benchmark_allocation.py [--ipopt-samples N]

Records a 5 s pattern-4 closed loop (pitch 20 deg, the pattern that drives the
allocation into its limits) flown with the NLP allocation, then replays its
reference CoGs, each warm-started from the angles of the sample before, through:

* the loop solver: the fast SQP as the closed loop runs it (``LOOP_ITERATIONS``
  iterations), compiled to C (cached), and the same in CasADi's VM;
* IPOPT (two phases, through ``nlpsol``), on every k-th sample;
* the rules of Eqs. 15-17, compiled.

Each solve is timed on its own (``time.perf_counter_ns`` around one call
through a ``Function.buffer``, so the figures include about 1 us of Python call
overhead); median and 99th percentile are printed. Then the throughput of a
batch of 10,000 random references through the fast solver (``SOLVE_ITERATIONS``
iterations from the nominal pose, one compiled mapped call).

A benchmark, not a test: nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import time

import casadi as ca
import numpy as np

import lavctl
from lavctl.controllers.allocation_nlp import LOOP_ITERATIONS, SOLVE_ITERATIONS, NlpAllocation
from lavctl.controllers.allocation_rules import rule_allocation
from lavctl.simulate import TABLE4, ClosedLoop, compile_function


def per_call_times(fun: ca.Function, columns: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Time one call per column set; returns (times in s, first output per call)."""
    buf, evaluate = fun.buffer()
    n = columns[0].shape[0]
    args = [np.ascontiguousarray(c[0]) for c in columns]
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


def run(ipopt_every: int = 10) -> dict:
    vehicle = lavctl.load_vehicle()
    params = vehicle.params
    nlp = NlpAllocation(params)
    flight = ClosedLoop(vehicle, allocation=nlp).fly(np.radians(TABLE4[4]), 5.0)
    g_refs = flight.cog_ref
    prev = np.vstack([flight.theta[:1], flight.theta_ref[:-1]])  # the angles each sample starts from

    g, p = ca.SX.sym("g", 2), ca.SX.sym("prev", 8)
    theta, _ = nlp(params, g, ca.SX.zeros(8), p)
    loop_fun = ca.Function("alloc_loop", [g, p], [theta], {"cse": True})
    loop_c, backend = compile_function(loop_fun, flags=("-O3",))
    rule_fun = ca.Function("alloc_rule", [g, p], [rule_allocation(params, g, p)], {"cse": True})
    rule_c, _ = compile_function(rule_fun, flags=("-O3",))

    out = {"backend": backend, "samples": g_refs.shape[0]}
    # Agreement of the replay with the flown references, a check the replay is the loop's.
    times, angles = per_call_times(loop_c, [g_refs, prev])
    out["replay_max_diff_rad"] = float(np.max(np.abs(angles - flight.theta_ref)))
    out["loop_c"] = times
    out["loop_vm"], _ = per_call_times(loop_fun, [g_refs, prev])
    out["rule_c"], _ = per_call_times(rule_c, [g_refs, flight.theta])
    ipopt = [nlp.solve(g_refs[k], prev[k], solver="ipopt") for k in range(0, g_refs.shape[0], ipopt_every)]
    out["ipopt"] = np.array([r.solve_time_s for r in ipopt])
    fast_at = [nlp.solve(g_refs[k], prev[k]) for k in range(0, g_refs.shape[0], ipopt_every)]
    out["ipopt_vs_fast_cog_m"] = float(max(np.linalg.norm(a.cog - b.cog) for a, b in zip(ipopt, fast_at)))
    out["unreachable_fraction"] = flight.allocation_summary()["unreachable_fraction"]
    # The loop's few iterations against a full solve: how much farther its CoG lands.
    picks = range(0, g_refs.shape[0], ipopt_every)
    loop_miss = np.linalg.norm(flight.cog_alloc[list(picks)] - g_refs[list(picks)], axis=1)
    full_miss = np.array([r.residual_m for r in fast_at])
    out["loop_extra_miss_m"] = float(np.max(loop_miss - full_miss))
    out["loop_exact_fraction"] = float(np.mean(loop_miss - full_miss < 1e-9))

    rng = np.random.default_rng(0)
    batch = rng.uniform([-0.02, -0.006], [0.02, 0.006], size=(10_000, 2))
    mapped, _ = compile_function(nlp._sqp.map(batch.shape[0]), flags=("-O3",))
    start = time.perf_counter()
    n = batch.shape[0]
    res = mapped(batch.T, np.zeros((8, n)), np.tile(nlp.setup.motion_weight[:, None], (1, n)),
                 np.tile(nlp.setup.nominal_weight[:, None], (1, n)))
    out["batch_s"] = time.perf_counter() - start
    cog = np.asarray(res[2]).T
    out["batch_reachable"] = float(np.mean(np.linalg.norm(cog - batch, axis=1) < 1e-7))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ipopt-every", type=int, default=10, help="solve every k-th sample with IPOPT")
    args = parser.parse_args()
    r = run(args.ipopt_every)
    print(f"pattern 4 (pitch 20 deg), {r['samples']} samples at 1 kHz, NLP allocation; reference out of reach in "
          f"{100 * r['unreachable_fraction']:.1f} % of them; backend {r['backend']}")
    print(f"replayed loop solver vs the flown references: {r['replay_max_diff_rad']:.1e} rad")
    print(f"{'allocation':<52}{'median [us]':>13}{'99th pct [us]':>15}{'vs loop':>9}")
    base = np.median(r["loop_c"])
    for label, key in (
        (f"loop solver: SQP, {LOOP_ITERATIONS} iterations, compiled C", "loop_c"),
        (f"loop solver: SQP, {LOOP_ITERATIONS} iterations, CasADi VM", "loop_vm"),
        (f"IPOPT, two phases (every {args.ipopt_every}th sample)", "ipopt"),
        ("rules (Eqs. 15-17), compiled C", "rule_c"),
    ):
        t = r[key] * 1e6
        print(f"{label:<52}{np.median(t):>13.2f}{np.percentile(t, 99):>15.2f}{np.median(t) / (base * 1e6):>8.1f}x")
    print(f"IPOPT vs the fast solver (full solve) on the achieved CoG: {r['ipopt_vs_fast_cog_m']:.1e} m")
    print(f"loop solver vs a full solve: within 1e-9 m in {100 * r['loop_exact_fraction']:.1f} % of the samples, "
          f"at most {r['loop_extra_miss_m'] * 1e3:.3f} mm farther from the reference")
    n = 10_000
    print(f"batch of {n} random references, SQP {SOLVE_ITERATIONS} iterations from the nominal pose, one compiled "
          f"call: {r['batch_s'] * 1e3:.1f} ms ({n / r['batch_s']:,.0f} solves/s; {100 * r['batch_reachable']:.1f} % reachable)")


if __name__ == "__main__":
    main()
