"""Benchmark of issue 16's targets: run-time parameters, and 1,000 flights across the cores.

    python analysis/benchmark_sweep.py [--flights 1000] [--repeat 7] [--workers N] [--warm]

Measures in one run (nothing here asserts a time):

1. One 10 s flight of pattern 1 (NLP allocation), best of ``--repeat``,
   variants interleaved so a neighbour's load hits each alike: the gains and
   all 60 plant parameters as run-time inputs (the default loop), against the
   same loop with every value compiled in (``tunable_gains=False,
   tunable_params=()``). Target: at most 1.1x.
2. ``--flights`` ten-second flights of pattern 1, each with its own parameter
   set (Sobol over eight of the model file's assumed parameters, seed 1), as
   ``lavctl sweep`` flies them: :func:`lavctl.exploration.sweep.run_sweep` on
   ``--workers`` local processes, metrics and the Parquet table included, the
   compile included (into an empty cache folder; ``--warm`` uses the cache).
   Against the ideal "one flight x count / cores" (the one flight measured in
   1., with its metrics). Targets: at most 60 s with the compile, at most 1.2x
   the ideal. Also against what the machine's cores give side by side: as many
   processes flying the same flights at once, with no sweep machinery (on a
   virtual machine whose cores share a physical core, this is well below
   "cores x one").
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

import lavctl
from lavctl import TABLE4, ClosedLoop
from lavctl.exploration.batch import flight_metrics

SPEC = """
[sweep]
samples = {n}
sampler = "sobol"
seed = 1

[[flight]]
pattern = 1
duration = 10.0

[parameters."body.mass"]
relative = 0.1
[parameters."body.inertia_yy"]
relative = 0.2
[parameters."leg.link_f.mass"]
relative = 0.2
[parameters."servo.roll.a2"]
relative = 0.3
[parameters."servo.yaw.a2"]
relative = 0.3
[parameters."servo.roll.kt"]
relative = 0.1
[parameters."rotor.speed_gain"]
relative = 0.3
[parameters."body.cog_offset_x"]
range = [-3, 3]
unit = "mm"

[[requirement]]
metric = "pitch.overshoot_pct"
max = 30
"""


def timed(fun) -> float:
    start = time.perf_counter()
    fun()
    return time.perf_counter() - start


def single(repeat: int) -> dict:
    vehicle = lavctl.load_vehicle()
    ref = np.radians(TABLE4[1])
    tunable = ClosedLoop(vehicle)
    baked = ClosedLoop(vehicle, tunable_gains=False, tunable_params=())
    t = {"input": [], "baked": [], "metrics": []}
    for _ in range(repeat):
        t["input"].append(timed(lambda: tunable.fly(ref, 10.0)))
        t["baked"].append(timed(lambda: baked.fly(ref, 10.0)))
        result = tunable.fly(ref, 10.0)
        t["metrics"].append(timed(lambda: flight_metrics(result)))
    return {k: min(v) for k, v in t.items()} | {"backend": tunable.backend,
                                                "inputs": tunable.n_plant_inputs + 9}


def _fly_many(count: int) -> float:
    """In a fresh process: build the loop (from the cache), then time ``count`` flights alone."""
    loop = ClosedLoop(lavctl.load_vehicle())
    ref = np.radians(TABLE4[1])
    loop.fly(ref, 10.0)
    return timed(lambda: [flight_metrics(loop.fly(ref, 10.0)) for _ in range(count)]) / count


def side_by_side(workers: int, count: int) -> float:
    """The machine's own scaling: ``workers`` processes flying at once, no sweep machinery; s per flight each."""
    import multiprocessing

    with multiprocessing.get_context("forkserver").Pool(workers) as pool:
        return max(pool.map(_fly_many, [count] * workers))


def sweep(flights: int, workers: int, warm: bool) -> dict:
    from lavctl import run_sweep

    with tempfile.TemporaryDirectory() as folder:
        spec = Path(folder) / "bench.toml"
        spec.write_text(SPEC.format(n=flights))
        previous = os.environ.get("LAVCTL_CACHE")
        if not warm:
            os.environ["LAVCTL_CACHE"] = str(Path(folder) / "cache")  # an empty cache: the compile is timed
        try:
            start = time.perf_counter()
            result = run_sweep(spec, Path(folder) / "out", workers=workers, progress=False, page=False)
            wall = time.perf_counter() - start
        finally:
            if previous is None:
                os.environ.pop("LAVCTL_CACHE", None)
            else:
                os.environ["LAVCTL_CACHE"] = previous
    return {"wall_s": wall, "failed": result.run.failed, "done": result.run.done,
            "p": result.probabilities[0] if result.probabilities else None}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--workers", type=int, default=os.cpu_count())
    parser.add_argument("--warm", action="store_true", help="use the compile cache (default: compile once, timed)")
    args = parser.parse_args()
    print(f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start")
    s = single(args.repeat)
    ratio = s["input"] / s["baked"]
    print(f"one 10 s flight ({s['backend']}): {s['inputs']} run-time inputs {s['input']:.4f} s, all compiled in "
          f"{s['baked']:.4f} s: {ratio:.3f}x (target <= 1.1); its metrics {s['metrics'] * 1e3:.1f} ms")
    together = side_by_side(args.workers, 40)
    one = s["input"] + s["metrics"]
    print(f"{args.workers} processes flying at once (no sweep machinery): {together * 1e3:.1f} ms per flight and its "
          f"metrics in each, against {one * 1e3:.1f} ms alone: the cores scale {args.workers * one / together:.2f}x")
    r = sweep(args.flights, args.workers, args.warm)
    ideal = one * args.flights / args.workers
    what = "from the cache" if args.warm else "the compile included"
    print(f"{r['done']} flights of 10 s on {args.workers} processes, {what}: {r['wall_s']:.1f} s (target <= 60 s); "
          f"ideal (one flight and its metrics) x {args.flights} / {args.workers} = {ideal:.1f} s: "
          f"{r['wall_s'] / ideal:.2f}x (target <= 1.2x); not finished: {r['failed'] or 'none'}")
    print(f"against what the cores do side by side ({together * 1e3:.1f} ms per flight): "
          f"{r['wall_s'] / (together * args.flights / args.workers):.2f}x, the compile and the workers' start included")
    if r["p"] is not None:
        print(f"P(pitch overshoot < 30 %) = {r['p'].estimate:.3f} [{r['p'].low:.3f}, {r['p'].high:.3f}]")


if __name__ == "__main__":
    main()
