"""Transmission zeros and closed-loop poles of the vehicle's axis loops, without the other axes' modes.

Both work on the minimal realisation of :mod:`lavctl.linear.realization`
(cluster-wise controllability and observability tests), because an axis plant
carries the whole vehicle's 37 states: its invariant zeros include every mode
that the axis's input cannot move or its output cannot see (a decoupling zero
sits on each), and its poles include the other axes' integrators.

**Zeros.** The invariant zeros of the minimal realisation are the finite
generalised eigenvalues of the Rosenbrock pencil ``[[A, B], [C, D]] - l
[[I, 0], [0, 0]]`` (``scipy.linalg.eig``). A non-square system has no square
pencil; it is squared down by two fixed random combinations of its outputs
(or inputs), and the zeros common to both are kept: a transmission zero
makes every combination lose rank, a spurious zero of one combination is
not a zero of the other. For the prototype (roll joints lowered 30 deg) the
torque-to-angle plants have zeros at +-4.421j rad/s (roll) and +-16.54j rad/s
(pitch), as ``control.minreal`` finds on roll and leaves under hidden
near-cancellations on pitch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg as sl

from .margins import MARGINAL_RATE
from .realization import RANK_TOL, Realization, realization_of, to_s

__all__ = ["INTEGRATOR_RADIUS", "MATCH_TOL", "Pole", "PoleSummary", "pole_summary", "transmission_zeros"]

#: Hidden poles within this distance of s = 0 (rad/s) are the uncontrolled integrators.
INTEGRATOR_RADIUS = 1e-3

#: Zeros common to two squared-down systems match to this relative distance.
MATCH_TOL = 1e-6


def _pencil_zeros(r: Realization, out_w=None, in_w=None) -> np.ndarray:
    b = r.B if in_w is None else r.B @ in_w
    c = r.C if out_w is None else out_w @ r.C
    d = r.D if out_w is None else out_w @ r.D
    d = d if in_w is None else d @ in_w
    n = r.order
    if n == 0:
        return np.zeros(0, complex)
    m = np.block([[r.A, b], [c, d]])
    e = np.zeros_like(m)
    e[:n, :n] = np.eye(n)
    with np.errstate(all="ignore"):
        alpha, beta = sl.eig(m, e, right=False, homogeneous_eigvals=True)
    # Infinite zeros: beta at rounding level against alpha.
    scale = np.abs(alpha) + np.abs(beta)
    finite = np.abs(beta) > 1e-11 * np.maximum(scale, 1e-300) * max(1.0, float(np.linalg.norm(r.A, 1)))
    return alpha[finite] / beta[finite]


def transmission_zeros(sys, *, tol: float = RANK_TOL) -> np.ndarray:
    """Transmission zeros of a SISO or MIMO system, hidden modes' decoupling zeros removed.

    Parameters
    ----------
    sys : control.StateSpace (or anything ``control.ss`` converts)
        Continuous or sampled.
    tol : float
        Relative rank tolerance of the minimal realisation's tests.

    Returns
    -------
    ndarray (complex)
        The zeros in the system's own domain (s in rad/s, or z), sorted by
        distance from s = 0 (use :func:`lavctl.linear.realization.to_s` for the
        s-plane equivalents of z-plane zeros).
    """
    if not isinstance(sys, control.StateSpace):
        sys = control.ss(sys)
    r = realization_of(sys, tol=tol)
    p, m = r.D.shape
    if p == m:
        z = _pencil_zeros(r)
    else:
        rng = np.random.default_rng(12)  # fixed: the result must not depend on the run
        k = min(p, m)

        def draw():
            q = rng.standard_normal((max(p, m), k))
            return np.linalg.qr(q)[0]

        w1, w2 = draw(), draw()
        z1 = _pencil_zeros(r, out_w=w1.T) if p > m else _pencil_zeros(r, in_w=w1)
        z2 = list(_pencil_zeros(r, out_w=w2.T) if p > m else _pencil_zeros(r, in_w=w2))
        z = []
        for x in z1:
            if z2:
                i = int(np.argmin(np.abs(np.array(z2) - x)))
                if abs(z2[i] - x) <= MATCH_TOL * max(1.0, abs(x)):
                    z.append(x)
                    z2.pop(i)
        z = np.array(z, complex)
    z = _clean(z)
    return z[np.argsort(np.abs(to_s(z, r.dt)), kind="stable")]


def _clean(x: np.ndarray) -> np.ndarray:
    """Rounding-level real or imaginary parts set to zero (so conjugate pairs print as such)."""
    x = np.asarray(x, complex).copy()
    mag = np.maximum(np.abs(x), 1e-300)
    x.real[np.abs(x.real) < 1e-9 * mag] = 0.0
    x.imag[np.abs(x.imag) < 1e-9 * mag] = 0.0
    return x


@dataclass(frozen=True)
class Pole:
    """One closed-loop pole (or conjugate pair, listed once with ``pair=True``)."""

    s: complex  # s-plane equivalent, rad/s (log(z) / dt for a sampled pole)
    z: complex | None  # the sampled pole itself, None for a continuous system
    pair: bool

    @property
    def decay_rate_s(self) -> float:
        """-Re s, 1/s (positive: decaying)."""
        return -self.s.real

    @property
    def natural_frequency_rad_s(self) -> float:
        return abs(self.s)

    @property
    def damping_ratio(self) -> float | None:
        return -self.s.real / abs(self.s) if abs(self.s) > 0 else None

    @property
    def time_constant_s(self) -> float | None:
        """1 / decay rate, s; None for a pole that does not decay."""
        return 1.0 / self.decay_rate_s if self.decay_rate_s > 0 else None

    def describe(self) -> str:
        if self.z is not None and self.z.imag == 0 and self.z.real < 0:
            # log(z) / dt of a negative z has Im s = pi / dt: a mode that flips sign each sample.
            change = "growing" if abs(self.z) > 1 else "decaying"
            return f"z = {self.z.real:.4g}: sign alternating each sample, {change} (x{abs(self.z):.4g} a sample)"
        if self.s.imag == 0:
            tau = self.time_constant_s
            if tau is None:
                return f"real, growing at {-self.decay_rate_s:.4g} /s"
            return f"real, decay {self.decay_rate_s:.4g} /s (time constant {tau:.3g} s)"
        zeta = self.damping_ratio
        return f"{self.natural_frequency_rad_s:.4g} rad/s, damping {zeta:.3g}" + (
            f", time constant {self.time_constant_s:.3g} s" if self.time_constant_s is not None else " (growing)")

    def to_dict(self) -> dict:
        d = {"real_rad_s": float(self.s.real), "imag_rad_s": float(self.s.imag), "pair": self.pair,
             "natural_frequency_rad_s": float(self.natural_frequency_rad_s),
             "damping_ratio": None if self.damping_ratio is None else float(self.damping_ratio),
             "time_constant_s": None if self.time_constant_s is None else float(self.time_constant_s)}
        if self.z is not None:
            d["z_real"], d["z_imag"], d["z_magnitude"] = float(self.z.real), float(self.z.imag), float(abs(self.z))
        return d


@dataclass(frozen=True)
class PoleSummary:
    """A loop's poles by decay rate, the other axes' uncontrolled integrators left out and counted.

    ``poles`` are the decaying ones, slowest first; ``unstable`` those growing
    (or on the boundary), listed apart; ``hidden_integrators`` counts the poles
    at s = 0 (z = 1) that the loop can neither move nor see, ``hidden_other``
    the other hidden modes (of which ``hidden_unstable`` grow).
    """

    dt: float
    poles: tuple
    unstable: tuple
    hidden_integrators: int
    hidden_other: int
    hidden_unstable: tuple

    def slowest(self, n: int = 4) -> tuple:
        return self.poles[:n]

    def describe(self, n: int = 4) -> str:
        parts = []
        if self.unstable:
            parts.append("unstable: " + "; ".join(p.describe() for p in self.unstable))
        if self.poles:
            parts.append("slowest: " + "; ".join(p.describe() for p in self.slowest(n)))
        if self.hidden_integrators:
            parts.append(f"{self.hidden_integrators} integrator(s) of the other axes left out (not controllable or "
                         "not observable from this loop)")
        if self.hidden_other:
            parts.append(f"{self.hidden_other} other mode(s) this loop neither moves nor sees left out"
                         + (f", {len(self.hidden_unstable)} of them growing" if self.hidden_unstable else ""))
        return ". ".join(parts)

    def to_dict(self) -> dict:
        return {"sampling_period_s": self.dt or None, "poles": [p.to_dict() for p in self.poles],
                "unstable": [p.to_dict() for p in self.unstable], "hidden_integrators": self.hidden_integrators,
                "hidden_other": self.hidden_other, "hidden_unstable": [p.to_dict() for p in self.hidden_unstable],
                "description": self.describe()}


def _poles(x, dt) -> list:
    x = _clean(np.asarray(x, complex))
    s = _clean(to_s(x, dt))
    out = []
    for xi, si in zip(x, s):
        if si.imag < 0 and not (dt and abs(abs(si.imag) - math.pi / dt) < 1e-9 / dt):
            continue  # the lower half of a pair
        pair = xi.imag != 0  # a negative real z has Im s = pi / dt but is one pole
        out.append(Pole(complex(si), complex(xi) if dt else None, bool(pair)))
    return out


def pole_summary(closed_loop, *, tol: float = RANK_TOL) -> PoleSummary:
    """Poles of a closed loop listed by decay rate (see :class:`PoleSummary`).

    Parameters
    ----------
    closed_loop : control.StateSpace
        Any closed loop (SISO or MIMO), continuous or sampled.
    tol : float
        Relative rank tolerance of the minimal realisation's tests.
    """
    if not isinstance(closed_loop, control.StateSpace):
        closed_loop = control.ss(closed_loop)
    r = realization_of(closed_loop, tol=tol)
    dt = r.dt
    kept = _poles(r.poles(), dt)
    decaying = sorted((p for p in kept if p.decay_rate_s > MARGINAL_RATE), key=lambda p: p.decay_rate_s)
    growing = sorted((p for p in kept if p.decay_rate_s <= MARGINAL_RATE), key=lambda p: p.decay_rate_s)
    hidden_s = to_s(r.hidden, dt)
    integrators = np.abs(hidden_s) <= INTEGRATOR_RADIUS
    other = r.hidden[~integrators]
    hidden_unstable = [p for p in _poles(other, dt) if p.decay_rate_s < -MARGINAL_RATE]
    return PoleSummary(dt, tuple(decaying), tuple(growing), int(np.sum(integrators)), int(other.size),
                       tuple(hidden_unstable))
