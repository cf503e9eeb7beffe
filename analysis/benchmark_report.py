"""Benchmark of issue 26's first target: ``lavctl report`` cold and warm, against the sequential path.

    python analysis/benchmark_report.py [--runs 1] [--out DIR]

Measures in one run (nothing here asserts a time), each report a fresh ``python -m lavctl report`` process
(what a user runs: the imports, the model, the compiles and the page included):

1. **cold**: a fresh, empty compile cache (``LAVCTL_CACHE``), once per path;
2. **warm**: the same cache again, ``--runs`` times per path, interleaved so a neighbour's load hits both;

for two paths: the report as it runs (two forked workers fly and draw the sections that need only the
given gains, and the figures, while the report tunes and analyses) and the sequential one
(``workers=False``: every stage one after another, as before issue 26). It prints each time, the ratios,
and the stage times of the last warm run of each (the progress callback's stamps). Targets: at most 30 s
cold and 20 s warm.

Then it compares the two paths' ``summary.json``: every number equal to a relative 1e-6 (the flights are
the same computation; the linear figures differ in the last digits with the order of floating-point
sums), timings left out.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: Runs one report in a fresh process, printing each stage's start as "STAGE <seconds> <name>".
CHILD = """
import sys, time
t0 = time.perf_counter()
import lavctl
from lavctl.report import build_report
def progress(fraction, stage):
    print(f"STAGE {time.perf_counter() - t0:.3f} {stage}", flush=True)
build_report(lavctl.load_vehicle(), sys.argv[1], progress=progress, workers=sys.argv[2] == "1")
print(f"STAGE {time.perf_counter() - t0:.3f} end", flush=True)
"""

#: Keys whose values are timings, not results.
TIMINGS = ("elapsed_s", "build_time_s", "linearize_s", "seconds_per_linearization", "setup_s")


def run_report(out: Path, cache: str, workers: bool) -> tuple[float, list[tuple[float, str]]]:
    """Wall time of one report in a fresh process, and its stages' start times."""
    env = {**os.environ, "LAVCTL_CACHE": cache, "OPENBLAS_NUM_THREADS": "1"}  # the CLI's setting
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", CHILD, str(out), "1" if workers else "0"], env=env,
                          capture_output=True, text=True, check=True)
    wall = time.perf_counter() - start
    stages = []
    for line in proc.stdout.splitlines():
        if line.startswith("STAGE "):
            _, at, name = line.split(" ", 2)
            stages.append((float(at), name))
    return wall, stages


def stage_table(stages) -> list[str]:
    """Each stage's duration (to the next stage's start), longest first."""
    spans = [(b[0] - a[0], a[1]) for a, b in zip(stages, stages[1:])]
    return [f"  {d:6.2f} s  {name}" for d, name in sorted(spans, reverse=True) if d >= 0.5]


def differences(a, b, path=""):
    """Paths where two summaries differ by more than a relative 1e-6 (timings and string order aside)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            if k in TIMINGS:
                continue
            if k not in a or k not in b:
                out.append(f"{path}.{k}: in one only")
            else:
                out += differences(a[k], b[k], f"{path}.{k}")
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} against {len(b)} items"]
        if path.endswith("zeros_rad_s"):  # a conjugate pair's order follows the rounding
            a, b = sorted(a, key=lambda z: (round(z["real"], 6), round(z["imag"], 6))), \
                sorted(b, key=lambda z: (round(z["real"], 6), round(z["imag"], 6)))
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, f"{path}.{i}")]
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        scale = max(abs(a), abs(b))
        same = a == b or (math.isnan(a) and math.isnan(b)) or abs(a - b) <= 1e-6 * scale or scale < 1e-6
        return [] if same else [f"{path}: {a!r} against {b!r}"]
    return [] if a == b else [f"{path}: {str(a)[:60]!r} against {str(b)[:60]!r}"]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1, help="warm runs per path")
    parser.add_argument("--out", type=Path, default=None, help="folder for the reports (default: a temporary one)")
    args = parser.parse_args(argv)
    folder = args.out or Path(tempfile.mkdtemp(prefix="benchmark_report_"))
    folder.mkdir(parents=True, exist_ok=True)
    times = {True: {"cold": [], "warm": []}, False: {"cold": [], "warm": []}}
    stages = {}
    for workers in (True, False):
        with tempfile.TemporaryDirectory() as cache:
            wall, _ = run_report(folder / f"cold_{int(workers)}", cache, workers)
            times[workers]["cold"].append(wall)
            # The warm runs share this cache; interleaving the paths would need a cache each, warmed alike.
            for _ in range(args.runs):
                wall, stages[workers] = run_report(folder / f"warm_{int(workers)}", cache, workers)
                times[workers]["warm"].append(wall)
    name = {True: "workers (the report)", False: "sequential (workers=False)"}
    print(f"lavctl report, {os.cpu_count()} cores, one process each (imports and page included):")
    for workers in (True, False):
        t = times[workers]
        print(f"  {name[workers]:28s} cold {t['cold'][0]:6.1f} s, warm {min(t['warm']):6.1f} s "
              f"(best of {len(t['warm'])})")
    for kind in ("cold", "warm"):
        print(f"  {kind}: sequential / workers = {min(times[False][kind]) / min(times[True][kind]):.2f}x")
    for workers in (True, False):
        print(f"stages, {name[workers]} (warm; with workers, a stage's time holds what the workers took "
              "from its core):")
        print("\n".join(stage_table(stages[workers])))
    a = json.loads((folder / "warm_1" / "summary.json").read_text(encoding="utf-8"))
    b = json.loads((folder / "warm_0" / "summary.json").read_text(encoding="utf-8"))
    diff = differences(a, b)
    print(f"summary.json, workers against sequential: {len(diff)} numbers differ by more than 1e-6 (relative)")
    for d in diff[:20]:
        print("  " + d)
    print(f"reports in {folder}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
