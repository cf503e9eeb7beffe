"""Benchmark of the component models: 10 s of single-leg servo motion at 1 kHz.

    python analysis/benchmark_models.py [--repeat N]

Three ways to fly the same 10 s reference (a 1 Hz, 20 deg sine) on the roll servo,
timed in the same run so the ratios hold on any machine:

* lavctl: ``simulate_leg``, the stick-slip step as a CasADi ``mapaccum`` per
  1000 samples (no Python per time step), compiled once with the joint's numbers
  as an input (``lavctl.dynamics.servo.parametric_trajectory``);
* the same ``mapaccum`` in CasADi's virtual machine with the joint's numbers
  folded in (``LegServo.trajectory``: what ``simulate_leg`` ran before, and runs
  without a C compiler);
* baseline 1: a Python loop calling the same step Function once per sample;
* baseline 2: scipy ``solve_ivp`` (LSODA, rtol 1e-8) on the smooth-friction
  ODE, a general-purpose integrator without true stick. It is so slow (the
  coil's 0.25 ms and the friction's smoothing make the ODE stiff) that it flies
  only the first second, and its time is scaled by 10.

Prints median wall times, real-time factors and ratios. A benchmark, not a test:
nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import statistics
import time
import timeit

import numpy as np
from scipy.integrate import solve_ivp

import lavctl
from lavctl import simulate_leg

DURATION = 10.0
SCIPY_DURATION = 1.0  # the scipy baseline flies this much and is scaled up


def run(repeat: int = 5) -> dict:
    """Time the three variants; returns median seconds and the angle difference (deg)."""
    vehicle = lavctl.load_vehicle()
    servo = vehicle.leg_servo("roll")
    n = int(DURATION / servo.dt)
    t = np.arange(n) * servo.dt
    amp, w = np.radians(20.0), 2 * np.pi
    ref, rate = amp * np.sin(w * t), amp * w * np.cos(w * t)
    inputs = np.vstack([ref, rate, np.zeros(n)])

    def lavctl_run():
        return simulate_leg(servo, theta_ref=ref, omega_ref=rate).theta

    def vm_run():
        x = np.zeros((3, 1))
        out = [np.zeros(1)]
        chunk = servo.trajectory.size2_in(1)
        padded = np.hstack([inputs, np.repeat(inputs[:, -1:], -n % chunk, axis=1)])
        for start in range(0, n, chunk):
            xs = np.asarray(servo.trajectory(x, padded[:, start:start + chunk])[0])
            out.append(xs[0, :min(chunk, n - start)])
            x = xs[:, min(chunk, n - start) - 1:min(chunk, n - start)]
        return np.concatenate(out)

    def python_loop():
        x = np.zeros(3)
        out = np.empty(n + 1)
        out[0] = 0.0
        for k in range(n):
            x = np.asarray(servo.step(x, inputs[:, k])[0]).ravel()
            out[k + 1] = x[0]
        return out

    def scipy_run():
        def f(tt, x):
            k = min(int(tt / servo.dt), n - 1)
            return np.asarray(servo.ode(x, inputs[:, k])).ravel()

        m = int(SCIPY_DURATION / servo.dt)
        sol = solve_ivp(f, (0.0, SCIPY_DURATION), np.zeros(3), method="LSODA", rtol=1e-8, atol=1e-10,
                        t_eval=np.arange(m + 1) * servo.dt)
        return sol.y[0]

    lavctl_run()  # warm-up: Function construction is paid once per vehicle
    result = {
        "lavctl_s": statistics.median(timeit.repeat(lavctl_run, number=1, repeat=repeat)),
        "vm_s": statistics.median(timeit.repeat(vm_run, number=1, repeat=repeat)),
        "python_loop_s": statistics.median(timeit.repeat(python_loop, number=1, repeat=max(1, repeat // 2))),
    }
    start = time.perf_counter()
    theta_scipy = scipy_run()
    result["scipy_lsoda_s"] = (time.perf_counter() - start) * DURATION / SCIPY_DURATION
    theta = lavctl_run()
    result["max_diff_vs_loop_deg"] = float(np.degrees(np.max(np.abs(theta - python_loop()))))
    result["max_diff_vs_vm_deg"] = float(np.degrees(np.max(np.abs(theta - vm_run()))))
    m = theta_scipy.size
    result["max_diff_vs_scipy_deg"] = float(np.degrees(np.max(np.abs(theta[:m] - theta_scipy))))
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="runs per variant (median reported)")
    args = parser.parse_args()
    r = run(args.repeat)
    base = r["lavctl_s"]
    print(f"10 s of roll-servo motion at 1 kHz ({DURATION / base:.0f}x real time with lavctl)")
    print(f"{'variant':<44}{'wall [s]':>10}{'vs lavctl':>12}")
    for label, key in (
        ("lavctl simulate_leg (mapaccum, compiled)", "lavctl_s"),
        ("the same mapaccum, CasADi virtual machine", "vm_s"),
        ("Python loop over the same step", "python_loop_s"),
        ("scipy LSODA, smooth friction (x10 of 1 s)", "scipy_lsoda_s"),
    ):
        print(f"{label:<44}{r[key]:>10.3f}{r[key] / base:>11.1f}x")
    print(f"largest angle difference: vs loop {r['max_diff_vs_loop_deg']:.1e} deg, "
          f"vs the virtual machine {r['max_diff_vs_vm_deg']:.1e} deg, "
          f"vs scipy (smooth friction, first second) {r['max_diff_vs_scipy_deg']:.3f} deg")


if __name__ == "__main__":
    main()
