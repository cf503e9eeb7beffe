"""Synthetic results tables for the statistics and page tests (the evaluator's columns, no flight flown)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lavctl.exploration.cases import METRICS, RESPONSE_POINTS, RESPONSES


@dataclass(frozen=True)
class Requirement:
    """Stand-in for the spec module's requirement: a metric within [min, max]; NaN fails."""

    metric: str
    min: float | None = None
    max: float | None = None
    name: str = ""

    def met(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        return (self.min is None or value >= self.min) and (self.max is None or value <= self.max)


def make_table(*, samples=200, flights=("pattern 1",), gain_sets=("model",), seed=0, not_flown=0):
    """A table where ``tracking.iae_deg_s = 3 a + 0.1 b + noise`` and ``c`` is unused.

    ``a``, ``b``, ``c`` are independent uniforms on [0, 1); the noise is normal with sd 0.1.
    ``pitch.settling_time_s`` is ``1 + a`` (so ``<= 1.5`` holds where a <= 0.5); ``body.mass`` is
    constant; the first ``not_flown`` samples of every flight and gain set diverged (metrics NaN).
    """
    rng = np.random.default_rng(seed)
    a, b, c = rng.random(samples), rng.random(samples), rng.random(samples)
    noise = rng.normal(0.0, 0.1, (len(gain_sets), len(flights), samples))
    cols = {name: [] for name in ("key", "sample", "flight", "gain_set", "status", "message", "a", "b", "c",
                                  "body.mass", *METRICS, *RESPONSES)}
    for gi, g in enumerate(gain_sets):
        for fi, f in enumerate(flights):
            for s in range(samples):
                flown = s >= not_flown
                cols["key"].append(f"{gi:02x}{fi:02x}{s:012x}")
                cols["sample"].append(s)
                cols["flight"].append(f)
                cols["gain_set"].append(g)
                cols["status"].append("ok" if flown else "diverged")
                cols["message"].append("" if flown else "attitude beyond 90 deg at t = 1.2 s")
                for name, v in (("a", a[s]), ("b", b[s]), ("c", c[s]), ("body.mass", 1.2)):
                    cols[name].append(v)
                for m in METRICS:
                    cols[m].append(math.nan)
                for name in RESPONSES:  # pitch steps 5 deg with time constant 0.2 + a s; roll, yaw stay 0
                    cols[name].append(np.full(RESPONSE_POINTS, math.nan))
                if flown:
                    time_s = np.linspace(0.0, 10.0, RESPONSE_POINTS)
                    cols["response.pitch_deg"][-1] = 5.0 * (1.0 - np.exp(-time_s / (0.2 + a[s])))
                    cols["response.roll_deg"][-1] = cols["response.yaw_deg"][-1] = np.zeros(RESPONSE_POINTS)
                    cols["tracking.iae_deg_s"][-1] = 3 * a[s] + 0.1 * b[s] + noise[gi, fi, s] + gi
                    cols["pitch.settling_time_s"][-1] = 1.0 + a[s]
                    cols["saturated"][-1] = float(a[s] > 0.9)
                    cols["servo.voltage_limit_fraction"][-1] = 0.02
    out = {}
    for name, values in cols.items():
        if name == "sample":
            out[name] = np.asarray(values, dtype=np.int64)
        elif name in ("key", "flight", "gain_set", "status", "message"):
            out[name] = np.asarray(values, dtype=str)
        else:
            out[name] = np.asarray(values, dtype=float)
    return out
