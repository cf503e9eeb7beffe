"""Benchmark of the gains as run-time inputs of the compiled loop, and of batch flights (issue 16 spike).

    python analysis/benchmark_tunable.py [--repeat R] [--flights N] [--threads T] [--cold]

Measures, in the same run, best of ``R`` with the variants interleaved (so a
neighbour's load hits each alike):

* one 10 s flight of pattern 1 (NLP allocation) with the gains a run-time input
  against the same loop with them compiled in (issue 16's target: at most 1.1x);
* ``N`` ten-second flights with different gains (Table 3 scaled by random
  factors in [0.7, 1.3], seed 1): one at a time, as one CasADi ``map(N,
  "thread", T)`` over the chunk (:meth:`ClosedLoop.fly_batch`), and in ``T``
  forked processes; each against one flight x N / T (issue 16's target: at
  most 1.2x) and extrapolated to 1,000 flights (target: at most 60 s on the
  2-core machine, the one compile included).

``--cold`` compiles the tunable loop once into an empty cache folder first, to
report the compile that the 1,000 flights' figure includes. A benchmark, not a
test: nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import tempfile
import time

import numpy as np

import lavctl
from lavctl.params import AxisGains, Gains
from lavctl.simulate import TABLE4, ClosedLoop

DURATION = 10.0

#: Set in the parent before forking, read by the workers (a fork shares the loaded library).
_LOOP: ClosedLoop | None = None


def random_gains(base: Gains, count: int, seed: int = 1) -> list[Gains]:
    """``count`` gain sets: each kp, kd of ``base`` scaled by its own factor in [0.7, 1.3]."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        axes = {}
        for axis in ("pitch", "roll", "yaw"):
            g = getattr(base, axis)
            f = rng.uniform(0.7, 1.3, 2)
            axes[axis] = AxisGains(g.kp * f[0], g.kd * f[1], g.tf)
        out.append(Gains(**axes))
    return out


def _fly_share(args) -> float:
    """A worker's flights (forked); returns a checksum so the work cannot be skipped."""
    reference, gain_sets = args
    return float(sum(_LOOP.fly(reference, DURATION, gains=g).attitude[-1, 0] for g in gain_sets))


def best(fun, times: list[float]) -> None:
    start = time.perf_counter()
    fun()
    times.append(time.perf_counter() - start)


def run(repeat: int, flights: int, threads: int, cold: bool) -> dict:
    global _LOOP
    vehicle = lavctl.load_vehicle()
    reference = np.radians(TABLE4[1])
    out = {"load": os.getloadavg()[0]}
    if cold:
        with tempfile.TemporaryDirectory() as folder:
            previous = os.environ.get("LAVCTL_CACHE")
            os.environ["LAVCTL_CACHE"] = folder
            try:
                start = time.perf_counter()
                ClosedLoop(vehicle)
                out["cold_build_s"] = time.perf_counter() - start
            finally:
                if previous is None:
                    del os.environ["LAVCTL_CACHE"]
                else:
                    os.environ["LAVCTL_CACHE"] = previous
    start = time.perf_counter()
    tunable = ClosedLoop(vehicle)
    out["warm_build_s"] = time.perf_counter() - start
    baked = ClosedLoop(vehicle, tunable_gains=False)
    out["backend"] = tunable.backend
    table3 = vehicle.params.gains

    single = {"input": [], "baked": []}
    for _ in range(repeat):
        best(lambda: tunable.fly(reference, DURATION, gains=table3), single["input"])
        best(lambda: baked.fly(reference, DURATION), single["baked"])
    out["single_input_s"], out["single_baked_s"] = min(single["input"]), min(single["baked"])
    out["single_diff"] = float(np.max(np.abs(tunable.fly(reference, DURATION, gains=table3).states
                                             - baked.fly(reference, DURATION).states)))

    gain_sets = random_gains(table3, flights)
    refs = np.tile(reference, (flights, 1))
    shares = [(reference, gain_sets[k::threads]) for k in range(threads)]
    _LOOP = tunable
    tunable.fly_batch(refs, 1e-3, gains=gain_sets, threads=threads)  # not timed: maps the chunk once
    batch = {"serial": [], "map": [], "processes": []}
    context = multiprocessing.get_context("fork")
    with context.Pool(threads) as pool:
        pool.map(_fly_share, [(reference, gain_sets[:1])] * threads)  # workers started outside the timing
        for _ in range(repeat):
            best(lambda: [tunable.fly(reference, DURATION, gains=g) for g in gain_sets], batch["serial"])
            best(lambda: tunable.fly_batch(refs, DURATION, gains=gain_sets, threads=threads), batch["map"])
            best(lambda: pool.map(_fly_share, shares), batch["processes"])
    out.update({f"batch_{k}_s": min(v) for k, v in batch.items()})
    serial = [tunable.fly(reference, DURATION, gains=g).states for g in gain_sets]
    mapped = tunable.fly_batch(refs, DURATION, gains=gain_sets, threads=threads)
    out["batch_diff"] = float(max(np.max(np.abs(a - b.states)) for a, b in zip(serial, mapped)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--flights", type=int, default=8)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--cold", action="store_true", help="time one compile into an empty cache first")
    args = parser.parse_args()
    r = run(args.repeat, args.flights, args.threads, args.cold)
    n, cores = args.flights, args.threads
    one = r["single_input_s"]
    print(f"backend {r['backend']}; load average at start {r['load']:.2f} on {os.cpu_count()} cores; "
          f"best of {args.repeat}, interleaved")
    if "cold_build_s" in r:
        print(f"build with compile (empty cache): {r['cold_build_s']:.2f} s; from the cache: {r['warm_build_s']:.2f} s")
    print(f"one 10 s flight: gains as input {one:.4f} s, compiled in {r['single_baked_s']:.4f} s, "
          f"ratio {one / r['single_baked_s']:.3f} (target <= 1.1); max state difference {r['single_diff']:.1e}")
    ideal = one * n / cores
    compile_s = r.get("cold_build_s", r["warm_build_s"])
    print(f"{n} flights of 10 s, different gains; ideal one flight x {n} / {cores} = {ideal:.3f} s")
    print(f"{'variant':<34}{'wall [s]':>10}{'vs ideal':>10}{'1000 flights [s]':>18}")
    for label, key in (("one at a time", "batch_serial_s"), (f"map(N, 'thread', {cores})", "batch_map_s"),
                       (f"{cores} forked processes", "batch_processes_s")):
        t = r[key]
        print(f"{label:<34}{t:>10.3f}{t / ideal:>9.2f}x{t / n * 1000 + compile_s:>18.1f}")
    what = "the compile" if "cold_build_s" in r else "the cached library's load (--cold: the compile)"
    print(f"(targets: <= 1.2x ideal, 1000 flights <= 60 s with the compile; included: {what}, {compile_s:.1f} s); "
          f"map vs one at a time max state difference {r['batch_diff']:.1e}")


if __name__ == "__main__":
    main()
