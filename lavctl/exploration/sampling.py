"""Distributions of varied parameters, and the samplers that turn a sweep spec into cases.

Every sampler but the grid draws points on the unit cube [0, 1)^d (one
dimension per varied parameter, then one per parameter of the identified
block) and maps each coordinate through its distribution's inverse CDF
(``ppf``). The identified block is a Gaussian copula: its coordinates become
standard normals, are correlated by the Cholesky factor of the fit's
correlation matrix, and are mapped to each parameter's lognormal. The grid
takes the cartesian product of every parameter's levels.

All values are SI. A draw that is not a value the parameter can take (a
non-positive mass) raises :class:`~lavctl.exploration.spec.SpecError`; the
distributions are built so that this cannot happen (see
:class:`Normal`), and the check is the safety net that makes sure.
"""

from __future__ import annotations

import itertools
import math
import warnings
from dataclasses import dataclass

import numpy as np
from scipy import stats
from scipy.stats import qmc

from .cases import Case

__all__ = ["SAMPLERS", "MAX_CASES", "Uniform", "Normal", "LogNormal", "Levels", "IdentifiedColumn",
    "IdentifiedBlock", "unit_samples", "grid_size", "sample_values", "cases"]

#: Samplers a spec may name.
SAMPLERS = ("grid", "random", "lhs", "sobol")

#: Largest number of cases (parameter samples x flights x gain sets) one spec may ask for.
#: A case row is about 40 floats, so the table is small; the bound is the flying: at a
#: few seconds of CPU per 10 s flight, 1e5 cases are days on a workstation's cores, and a
#: grid's product easily reaches 1e9 by mistake (ten parameters at eight levels).
MAX_CASES = 100_000

# Unit-cube coordinates are kept this far inside (0, 1): a coordinate of exactly 0 (possible
# for the random sampler and a scrambled Sobol point) would map to -inf through a normal's ppf.
_U_EPS = 2.0**-53


# ---------------------------------------------------------------------------
# distributions (SI values)


@dataclass(frozen=True)
class Uniform:
    """Uniform between ``low`` and ``high`` (SI), ``low <= high``."""

    low: float
    high: float

    def ppf(self, u: np.ndarray) -> np.ndarray:
        return self.low + (self.high - self.low) * np.asarray(u, dtype=float)

    def describe(self) -> dict:
        return {"distribution": "uniform", "low": self.low, "high": self.high}


@dataclass(frozen=True)
class Normal:
    """Normal with ``mean`` and ``sd`` (SI), truncated to [``low``, ``high``], the values the parameter can take.

    The spec loader refuses a normal whose probability outside that interval
    exceeds :data:`lavctl.exploration.spec.MAX_TRUNCATED_MASS`; below it the
    truncation moves the mean by less than 0.004 sd (an inverse Mills ratio at
    3.09 sd), and no draw is ever non-physical.
    """

    mean: float
    sd: float
    low: float = -math.inf
    high: float = math.inf

    def _dist(self):
        a, b = (self.low - self.mean) / self.sd, (self.high - self.mean) / self.sd
        if math.isinf(a) and math.isinf(b):
            return stats.norm(self.mean, self.sd)
        return stats.truncnorm(a, b, loc=self.mean, scale=self.sd)

    def ppf(self, u: np.ndarray) -> np.ndarray:
        return self._dist().ppf(np.asarray(u, dtype=float))

    def describe(self) -> dict:
        return {"distribution": "normal", "mean": self.mean, "sd": self.sd, "low": self.low, "high": self.high}


@dataclass(frozen=True)
class LogNormal:
    """Lognormal whose values have arithmetic ``mean`` and ``sd`` (SI, mean > 0): always positive.

    ``log(x)`` is normal with ``sigma**2 = log(1 + (sd/mean)**2)`` and ``mu = log(mean) - sigma**2 / 2``.
    """

    mean: float
    sd: float

    @property
    def sigma(self) -> float:
        return math.sqrt(math.log1p((self.sd / self.mean) ** 2))

    @property
    def mu(self) -> float:
        return math.log(self.mean) - 0.5 * self.sigma**2

    def ppf(self, u: np.ndarray) -> np.ndarray:
        return np.exp(self.mu + self.sigma * stats.norm.ppf(np.asarray(u, dtype=float)))

    def describe(self) -> dict:
        return {"distribution": "lognormal", "mean": self.mean, "sd": self.sd}


@dataclass(frozen=True)
class Levels:
    """Explicit levels (SI): the grid's product takes each; the other samplers draw one, each equally likely."""

    values: tuple[float, ...]

    def ppf(self, u: np.ndarray) -> np.ndarray:
        k = np.minimum((np.asarray(u, dtype=float) * len(self.values)).astype(int), len(self.values) - 1)
        return np.asarray(self.values, dtype=float)[k]

    def describe(self) -> dict:
        return {"distribution": "levels", "values": list(self.values)}


Distribution = Uniform | Normal | LogNormal | Levels


@dataclass(frozen=True)
class IdentifiedColumn:
    """One parameter of an identified block: ``value = median * exp(sigma * z[index]) - offset``.

    ``z`` are the block's correlated standard normals; a parameter tied to
    another (Ke = Kt) shares its index. ``offset`` is the links' inertia for
    the servo's armature inertia (J_leg less the links), else 0.
    """

    name: str
    index: int
    median: float
    sigma: float
    offset: float = 0.0


@dataclass(frozen=True)
class IdentifiedBlock:
    """Servo parameters from ``lavctl identify``: lognormal estimates with the fit's correlations.

    Attributes
    ----------
    source : str
        The file they were read from.
    axis : str
        ``"yaw"`` or ``"roll"``.
    symbols : tuple of str
        The fit's parameters behind each dimension of ``z`` (``"Kt"``, ...).
    correlation : tuple of tuple of float
        Correlation of the log-parameters, one row per symbol (the identity where the
        file carries none).
    columns : tuple of IdentifiedColumn
    skipped : tuple of str
        Fitted parameters not varied: no standard error of their own (the data do not
        bound them, or J is not determined), or no run-time parameter (G).
    """

    source: str
    axis: str
    symbols: tuple[str, ...]
    correlation: tuple[tuple[float, ...], ...]
    columns: tuple[IdentifiedColumn, ...]
    skipped: tuple[str, ...] = ()

    @property
    def dimension(self) -> int:
        return len(self.symbols)

    def values(self, z: np.ndarray) -> dict[str, np.ndarray]:
        """Each column's values from correlated standard normals ``z`` (shape (n, dimension)).

        A spread so wide that a draw overflows gives inf, which :func:`sample_values` refuses
        naming the block (no NumPy warning beside it).
        """
        with np.errstate(over="ignore"):
            return {c.name: c.median * np.exp(c.sigma * z[:, c.index]) - c.offset for c in self.columns}


# ---------------------------------------------------------------------------
# samplers


def unit_samples(sampler: str, n: int, d: int, seed: int) -> np.ndarray:
    """``n`` points on [0, 1)^d from ``sampler`` ("random", "lhs" or "sobol"), reproducible from ``seed``.

    Sobol is scrambled (Owen's, scipy's default) and seeded; its balance holds for ``n``
    a power of two (a warning otherwise, silenced here: the spec's docs say so).
    """
    if d == 0:
        return np.zeros((n, 0))
    rng = np.random.default_rng(seed)
    if sampler == "random":
        u = rng.random((n, d))
    elif sampler == "lhs":
        u = qmc.LatinHypercube(d, seed=rng).random(n)
    elif sampler == "sobol":
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*balance properties of Sobol.*")
            u = qmc.Sobol(d, scramble=True, seed=rng).random(n)
    else:
        raise ValueError(f"unknown sampler {sampler!r} (expected one of {', '.join(SAMPLERS[1:])})")
    return np.clip(u, _U_EPS, 1.0 - _U_EPS)


def grid_size(parameters: dict) -> int:
    """Number of points of the grid over ``parameters`` (name -> :class:`Levels`): the product of their levels."""
    return math.prod(len(dist.values) for dist in parameters.values())


def sample_values(spec) -> tuple[list[str], np.ndarray]:
    """The parameter samples of a spec: names (sorted) and an (samples, names) array of SI values.

    Raises
    ------
    SpecError
        If a draw is not a value its parameter can take (the safety net; see :class:`Normal`).
    """
    from .spec import SpecError, domain, parameter_key

    params = spec.parameters
    names = sorted(params)
    if spec.sampler == "grid":
        rows = list(itertools.product(*(params[k].values for k in names)))
        values = np.asarray(rows, dtype=float).reshape(len(rows), len(names))
        return names, values
    block = spec.identified
    d_block = block.dimension if block else 0
    u = unit_samples(spec.sampler, spec.samples, len(names) + d_block, spec.seed)
    columns = [params[k].ppf(u[:, j]) for j, k in enumerate(names)]
    if block is not None:
        chol = np.linalg.cholesky(np.asarray(block.correlation, dtype=float))
        z = stats.norm.ppf(u[:, len(names):]) @ chol.T  # the Gaussian copula
        drawn = block.values(z)
        extra = sorted(drawn)
        names = names + extra
        columns += [drawn[k] for k in extra]
        order = np.argsort(names, kind="stable")
        names = [names[i] for i in order]
        columns = [columns[i] for i in order]
    values = np.column_stack(columns) if columns else np.zeros((spec.samples, 0))
    from_block = {c.name for c in block.columns} if block is not None else set()
    for j, name in enumerate(names):
        ok, what = domain(name)
        bad = ~(np.isfinite(values[:, j]) & ok(values[:, j]))
        if bad.any():
            i = int(np.argmax(bad))
            drew = f"sample {i} drew {values[i, j]:.6g} (SI), which {what}"
            if name in from_block:  # named where the spec has it: the [identified] block, not [parameters]
                raise SpecError(spec.path, "identified", f"{name}, from {block.source}: {drew}")
            raise SpecError(spec.path, parameter_key(name), drew)
    return names, values


def cases(spec) -> list[Case]:
    """The cases of a sweep spec: samples x flights x gain sets, sample-major, SI values sorted by name.

    Cases of one parameter sample share its index ``sample`` across flights and gain sets.

    Parameters
    ----------
    spec : lavctl.exploration.spec.SweepSpec

    Returns
    -------
    list of Case
    """
    names, values = sample_values(spec)
    out = []
    for i, row in enumerate(values):
        pairs = tuple((k, float(v)) for k, v in zip(names, row))
        for flight in spec.flights:
            for label, _gains in spec.gain_sets:
                out.append(Case(flight=flight, values=pairs, gain_set=label, sample=i))
    return out
