"""The sampled-data closed loop: the paper's controller flying the vehicle at 1 kHz.

Per control period ``dt`` (the paper's 1 ms): the controller samples the state
and computes the servo and rotor references, which are held (zero-order hold)
while the plant is integrated over the period by :mod:`lavctl.integrator`.
Controller and plant step are one CasADi Function, run as a ``mapaccum`` over
chunks of samples, so no Python code runs per time step.

**Speed.** Where a C compiler is found (``cc``, ``gcc`` or ``clang``, or
``$CC``), the chunk Function is generated as C, compiled once and cached by a
hash of its source (``$LAVCTL_CACHE``, default ``~/.cache/lavctl``). A second
run with the same model, allocation and ``dt`` loads the cached library. The
gains are a run-time input of the compiled code (``ClosedLoop.fly(...,
gains=...)``, :meth:`ClosedLoop.with_gains`): a new gain set compiles nothing.
Without a compiler it runs in CasADi's virtual machine, with the same numbers,
more slowly.

The C source (tens of MB for some Functions) is generated in a per-process
build folder inside the cache (``.build.lavctl-HOST-PID-*``), removed when the
compile ends, fails or is interrupted; one a killed process left is swept at the
next compile. Where the cache folder cannot be created or written (a read-only
home, ``LAVCTL_CACHE`` naming a file), a private folder in the system temp
stands in for the run, with a :class:`~lavctl.errors.LavctlWarning`; where no
folder can be written at all, the virtual machine runs.
"""

from __future__ import annotations

import atexit
import copy
import errno
import hashlib
import logging
import math
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import casadi as ca
import numpy as np

from .bounds import MAX_PLANT_SUBSTEPS, check_samples
from .conventions import AXES, joint_signal_names
from .controllers.allocation.nlp import REACH_TOL_M, NlpAllocation, check_weights
from .controllers.allocation.rules import rule_allocation
from .controllers.attitude import attitude_rates_pry
from .controllers.sampled import N_GAINS, build_controller, gain_vector
from .dynamics.cog import build_mass_properties
from .dynamics.plant import N_STATES, OMEGA_B, QUAT, STATE_NAMES, THETA, THETA_DOT, build_plant
from .dynamics.rotor import speed_controller_voltage, trim as rotor_trim
from .dynamics.tunable import TUNABLE_PARAMETERS, nominal_value, symbolic_params, value_vector, with_values
from .dynamics.servo import pd_voltage
from . import fileio
from .errors import LavctlWarning, SimulationError
from .fileio import write_columns_csv
from .integrator import apply_stops, build_deferred_step
from .vehicle import check_hover_supply, check_hover_thrusts, hover_thrusts
from .metrics import ActuatorMetrics, StepMetrics, actuator_metrics, step_metrics
from .params import VehicleParams

#: Table 4: reference (pitch, roll, yaw) in degrees of each simulation pattern.
TABLE4: dict[int, tuple[float, float, float]] = {
    1: (5.0, 0.0, 0.0),
    2: (0.0, 5.0, 0.0),
    3: (0.0, 0.0, 20.0),
    4: (20.0, 0.0, 0.0),
    5: (0.0, 20.0, 0.0),
    6: (0.0, 25.0, 0.0),
    7: (0.0, 0.0, 10.0),
    8: (0.0, 0.0, 30.0),
}

#: A simulation stops with an error when |pitch| exceeds this (Z-Y-X Euler singularity at 90 deg).
PITCH_LIMIT_RAD = math.radians(80.0)

#: A simulation stops with an error when |roll| exceeds this. Roll has no Euler singularity; the bound is
#: where the flight is lost: the rotors thrust along body z, and at 80 deg only cos(80 deg) = 17 % of the
#: thrust holds the height, which would ask 5.8 times the hover thrust; the prototype's rotors give at
#: most about (11.1 V / 5.03 V)^2 = 4.9 times it (supply over hover voltage, thrust ~ speed^2 ~ voltage^2).
#: The same bound as pitch keeps the envelope symmetric; Table 4 flies at most 25 deg.
ROLL_LIMIT_RAD = math.radians(80.0)

CHUNK = 1000

#: Length of the state carried between samples: the plant state, the joints to
#: stop and the joints at rest (see :func:`lavctl.integrator.build_deferred_step`),
#: the last leg angle references (the allocation's warm start and the servo
#: reference rate's memory) and the derivative filters' states (3).
N_CARRIED = N_STATES + 27

#: Default final window of the steady-state metrics, s.
DEFAULT_TAIL_S = 2.0


def _cache_dir() -> Path:
    root = os.environ.get("LAVCTL_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "lavctl")
    return Path(root)


#: This process's private fallback cache, made when the cache folder cannot be used; removed at exit.
_private_cache: Path | None = None


def _private_cache_dir() -> Path:
    """A private folder in the system temp for this process's compiled code (removed at exit)."""
    global _private_cache
    if _private_cache is None or not _private_cache.is_dir():
        temp = Path(tempfile.gettempdir())
        fileio.sweep_stale(temp, "lavctl-cache")
        _private_cache = fileio.make_temp_dir(temp, "lavctl-cache")
        _private_cache.chmod(0o700)  # compiled code that this process loads: nobody else's to replace
        atexit.register(fileio.remove_path, _private_cache)
    return _private_cache


def _staging_folder() -> tuple[Path, Path]:
    """(cache, staging): the cache folder and a per-process build folder inside it.

    Stale build folders and staged libraries of killed processes are swept first.
    Where the cache folder cannot be created or written, a private folder in the
    system temp stands in (:func:`_private_staging`).
    """
    cache = _cache_dir()
    try:
        cache.mkdir(parents=True, exist_ok=True)
        fileio.sweep_stale(cache)
        return cache, fileio.make_temp_dir(cache, "build")
    except FileExistsError:
        reason = "it exists and is not a folder"
    except OSError as exc:
        reason = exc.strerror or str(exc)
    return _private_staging(cache, reason)


def _private_staging(cache: Path, reason: str) -> tuple[Path, Path]:
    """The private fallback cache and a build folder in it, with a :class:`LavctlWarning` saying why."""
    private = _private_cache_dir()
    if str(cache) not in _warned_caches:  # once per folder and process
        _warned_caches.add(str(cache))
        warnings.warn(f"compile cache {cache} cannot be used ({reason}); compiling into the private folder "
                      f"{private} for this run only (set LAVCTL_CACHE to a writable folder)", LavctlWarning,
                      stacklevel=4)
    return private, fileio.make_temp_dir(private, "build")


_warned_caches: set[str] = set()


def _find_compiler() -> str | None:
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _compiler_identity(compiler: str) -> str:
    """What makes a compiled library valid: compiler, its version, the machine."""
    try:
        version = subprocess.run([compiler, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        version = ""
    return f"{compiler}|{version.splitlines()[0] if version else '?'}|{platform.machine()}|{ca.__version__}"


#: Where a compile about to happen is announced (INFO): the library never prints; the CLI shows it.
COMPILE_LOG = logging.getLogger("lavctl.compile")

#: Generated C the compiler gets through per second at -O2, bytes/s: the closed loop's 340 kB took 2.7 s
#: on the 2-core reference machine. Only for the announced estimate.
COMPILE_BYTES_PER_S = 125e3

#: How a compile is announced, by the start of the function's name.
_COMPILE_WHAT = {"lavctl_closed_loop": "the closed loop", "servo_sensitivity": "the servo model for the fit"}


def _in_vm(fun: ca.Function, reason: str) -> tuple[ca.Function, str]:
    """``fun`` to run in CasADi's virtual machine, with a warning saying why (same numbers, slower)."""
    reason = " ".join(reason.split())
    warnings.warn(f"running in CasADi's virtual machine, more slowly ({reason})", LavctlWarning, stacklevel=3)
    return fun, f"casadi-vm ({reason})"


def compile_function(fun: ca.Function, *, flags=("-O2",)) -> tuple[ca.Function, str]:
    """A compiled equivalent of ``fun`` (cached on disk), or ``fun`` itself without a compiler.

    The cache key hashes the generated C source, the flags, the compiler and its
    version, the machine architecture and the CasADi version. When no cached
    library exists, an INFO record on :data:`COMPILE_LOG` says so before the
    compiler runs ("compiling the closed loop (once, about 3 s)...").

    Returns
    -------
    (function, backend) : (casadi.Function, str)
        ``backend`` is ``"compiled"``, or ``"casadi-vm"`` with the reason in
        parentheses when no library could be built.
    """
    compiler = _find_compiler()
    if compiler is None:
        return fun, "casadi-vm (no C compiler found)"
    try:
        cache, stage = _staging_folder()
    except OSError as exc:  # not even the system temp: the virtual machine needs no files
        return _in_vm(fun, f"no folder to compile in: {exc.strerror or exc}")
    try:
        try:
            lib = _build(fun, flags, compiler, cache, stage)
        except OSError as exc:  # the cache's disk is full or read-only: once more in the private folder
            if cache == _private_cache:
                raise
            fileio.remove_path(stage)
            cache, stage = _private_staging(cache, f"{exc.strerror or exc}")
            lib = _build(fun, flags, compiler, cache, stage)
    except _CompileFailed as exc:
        return _in_vm(fun, f"compile failed: {exc}")
    except (OSError, RuntimeError) as exc:  # the VM needs no files
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        return _in_vm(fun, f"compiling failed: {where}{getattr(exc, 'strerror', None) or exc}")
    finally:
        fileio.remove_path(stage)
    return ca.external(fun.name(), str(lib)), "compiled"


class _CompileFailed(Exception):
    """The C compiler refused the generated source (its first line of complaint is the message)."""


def _build(fun: ca.Function, flags, compiler: str, cache: Path, stage: Path) -> Path:
    """Generate ``fun``'s C source in ``stage`` and compile it into ``cache``, unless it is there; the library."""
    src = stage / "lavctl_fun.c"
    cg = ca.CodeGenerator(src.name, {"with_header": False})
    cg.add(fun)
    cg.generate(str(stage) + os.sep)
    code = src.read_bytes()
    # CasADi writes the file without checking the writes: a full disk leaves it cut short, silently.
    if not code.rstrip().endswith(b"#endif"):
        raise OSError(errno.ENOSPC, "the generated source was cut short, the disk full?", str(src))
    identity = (" ".join(flags) + "|" + _compiler_identity(compiler)).encode()
    key = hashlib.sha256(code + identity).hexdigest()[:24]
    name = f"{fun.name()}_{key}.so"
    lib = cache / name
    shared = _cache_dir() / name
    if cache != _cache_dir() and shared.is_file():  # a read-only cache still serves what it holds
        return shared
    if not lib.exists():
        what = next((text for prefix, text in _COMPILE_WHAT.items() if fun.name().startswith(prefix)), fun.name())
        # "once": the library is cached; the private fallback folder goes with the process.
        when = "this run only" if cache == _private_cache else "once"
        COMPILE_LOG.info("compiling %s (%s, about %.0f s)...", what, when, max(1.0, len(code) / COMPILE_BYTES_PER_S))
        out = stage / "lib.so"
        proc = subprocess.run(
            [compiler, "-shared", "-fPIC", *flags, str(src), "-o", str(out), "-lm"],
            capture_output=True, text=True,
        )
        if proc.returncode != 0:
            if "No space left" in proc.stderr:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(out))
            raise _CompileFailed((proc.stderr.strip().splitlines() or ["unknown error"])[0][:120])
        os.replace(out, lib)  # atomic, and in the same folder tree: a concurrent run sees all or nothing
    return lib


#: Labels of :func:`classify_allocation`, by code.
ALLOCATION_LABELS: tuple[str, ...] = ("met", "outside", "outside_not_converged", "not_converged", "invalid")
MET, OUTSIDE, OUTSIDE_NOT_CONVERGED, NOT_CONVERGED, INVALID = range(len(ALLOCATION_LABELS))


@dataclass(frozen=True)
class AllocationClassification:
    """Why each sample's allocated CoG missed its reference, decided by the exact reachable set.

    Attributes
    ----------
    labels : ndarray (n,) of int
        Codes into :data:`ALLOCATION_LABELS`: ``met`` (the allocated CoG is within
        ``tol_m`` of the reference, which is therefore reachable); ``outside``
        (the reference is farther than ``tol_m`` from the reachable set and the
        allocation landed within ``tol_m`` of as close as it can get);
        ``outside_not_converged`` (outside, and the allocation landed more than
        ``tol_m`` farther than the nearest reachable point); ``not_converged``
        (the reference is reachable, the allocation missed it by more than
        ``tol_m``); ``invalid`` (a non-finite reference or allocated CoG).
    failed : ndarray (n,) of bool
        Where the allocation fell back to the last angles (``alloc_failed``); a
        sample is labelled independently of this flag.
    distance_m : ndarray (n,)
        Distance of the reference from the reachable set, m (0 where it was met,
        NaN where invalid).
    excess_m : ndarray (n,)
        How much farther the allocated CoG is from the reference than the nearest
        reachable point, m (the solver's miss beyond what the set allows).
    tol_m : float
    """

    labels: np.ndarray
    failed: np.ndarray
    distance_m: np.ndarray
    excess_m: np.ndarray
    tol_m: float

    def fraction(self, *labels: int) -> float:
        """Fraction of the samples with any of the given label codes."""
        return float(np.mean(np.isin(self.labels, labels))) if self.labels.size else 0.0

    def _largest(self, values, *labels) -> float:
        on = np.isin(self.labels, labels)
        return float(values[on].max()) if on.any() else 0.0

    @property
    def outside_fraction(self) -> float:
        """Samples whose reference is outside the reachable set (wherever the allocation landed)."""
        return self.fraction(OUTSIDE, OUTSIDE_NOT_CONVERGED)

    @property
    def not_converged_fraction(self) -> float:
        """Samples whose reference is reachable but was missed by more than ``tol_m``."""
        return self.fraction(NOT_CONVERGED)

    @property
    def outside_not_converged_fraction(self) -> float:
        """Outside samples where the allocation stopped more than ``tol_m`` short of the nearest point."""
        return self.fraction(OUTSIDE_NOT_CONVERGED)

    @property
    def failure_fraction(self) -> float:
        return float(np.mean(self.failed)) if self.failed.size else 0.0

    @property
    def max_outside_m(self) -> float:
        """Largest distance of an outside reference from the reachable set, m."""
        return self._largest(self.distance_m, OUTSIDE, OUTSIDE_NOT_CONVERGED)

    @property
    def max_not_converged_m(self) -> float:
        """Largest miss of a reachable reference (beyond the nearest point, which is within ``tol_m``), m."""
        return self._largest(self.excess_m, NOT_CONVERGED)

    @property
    def max_outside_not_converged_m(self) -> float:
        """Largest distance beyond the nearest reachable point where an outside reference was missed, m."""
        return self._largest(self.excess_m, OUTSIDE_NOT_CONVERGED)

    def to_dict(self) -> dict:
        return {
            "tol_mm": self.tol_m * 1e3,
            "outside_fraction": self.outside_fraction,
            "max_outside_mm": self.max_outside_m * 1e3,
            "not_converged_fraction": self.not_converged_fraction,
            "max_not_converged_mm": self.max_not_converged_m * 1e3,
            "outside_not_converged_fraction": self.outside_not_converged_fraction,
            "max_outside_not_converged_mm": self.max_outside_not_converged_m * 1e3,
            "failure_fraction": self.failure_fraction,
            "invalid_fraction": self.fraction(INVALID),
        }


def classify_allocation(region, cog_ref, cog_alloc, failed, tol_m: float = REACH_TOL_M) -> AllocationClassification:
    """Label every sample of a flight by why its allocated CoG missed the reference.

    Only the samples missed by more than ``tol_m`` are looked up in the
    region: a reference met within ``tol_m`` is reachable by witness (the
    allocated angles), so flights where the allocation meets its references
    cost no region queries.

    Parameters
    ----------
    region : lavctl.controllers.allocation.reachable.ReachableRegion
        The allocation's exact reachable set (:func:`lavctl.controllers.allocation.reachable.exact_reachable_set`).
    cog_ref, cog_alloc : array_like (n, 2)
        Reference CoG and the CoG of the allocated angles, m.
    failed : array_like (n,) of bool
    tol_m : float
        m; default :data:`lavctl.controllers.allocation.nlp.REACH_TOL_M`.

    Returns
    -------
    AllocationClassification
    """
    ref = np.asarray(cog_ref, dtype=float)
    alloc = np.asarray(cog_alloc, dtype=float)
    failed = np.asarray(failed, dtype=bool).reshape(-1)
    if ref.ndim != 2 or ref.shape[1] != 2 or alloc.shape != ref.shape or failed.shape != (ref.shape[0],):
        raise ValueError(f"cog_ref and cog_alloc must be (n, 2) and failed (n,), got {ref.shape}, {alloc.shape}, "
                         f"{failed.shape}")
    if not (math.isfinite(tol_m) and tol_m > 0):
        raise ValueError(f"tol_m must be a positive finite distance in m, got {tol_m!r}")
    n = ref.shape[0]
    miss = np.linalg.norm(alloc - ref, axis=1)
    valid = np.isfinite(miss)
    labels = np.full(n, MET, dtype=np.int8)
    labels[~valid] = INVALID
    distance = np.where(valid, 0.0, np.nan)
    excess = np.where(valid, miss, np.nan)
    ask = np.flatnonzero(valid & (miss > tol_m))
    if ask.size:
        dist, _ = region.nearest(ref[ask])
        distance[ask] = dist
        excess[ask] = miss[ask] - dist
        outside = dist > tol_m
        labels[ask] = np.where(outside, np.where(excess[ask] > tol_m, OUTSIDE_NOT_CONVERGED, OUTSIDE), NOT_CONVERGED)
    return AllocationClassification(labels, failed.copy(), distance, excess, float(tol_m))


@dataclass(frozen=True)
class FlightResult:
    """A closed-loop flight, sampled at the control rate.

    Angles in rad, rates in rad/s (the ``columns`` and ``metrics`` views give
    degrees). Arrays have one row per sample ``t[k] = k * dt``.

    Attributes
    ----------
    t : ndarray (n,)
    reference : ndarray (3,)
        (pitch, roll, yaw) reference, rad.
    attitude, rates : ndarray (n, 3)
        Measured (pitch, roll, yaw) and their rates.
    theta, theta_ref : ndarray (n, 8)
        Leg angles and their servo references (yaw x 4, roll x 4).
    psi, psi_ref : ndarray (n, 2)
        Rotor speeds and references (front, rear), rad/s.
    cog, cog_ref : ndarray (n, 3), (n, 2)
        Actual CoG (body frame, m) and the controller's reference CoG (Eq. 19).
    cog_alloc : ndarray (n, 2)
        The CoG the allocated leg angles give (Eqs. 13-14), m: ``cog_ref``
        where the reference is within reach.
    alloc_failed : ndarray (n,) of bool
        Samples where the allocation failed and the last angles were kept.
    torque : ndarray (n, 3)
        Torque command (pitch, roll, yaw), N*m (Eq. 18).
    servo_voltage, servo_current : ndarray (n, 8)
    rotor_voltage : ndarray (n, 2), optional
        The rotor speed controllers' output at each sample, V.
    states : ndarray (n, 41)
        The full state (see :mod:`lavctl.dynamics.plant`).
    allocation : str
        Which allocation flew it.
    backend : str
        ``"compiled"``, or ``"casadi-vm"`` (with the reason when compiling failed).
    params : lavctl.params.VehicleParams, optional
        The vehicle flown: its servo resistances, supply voltages and joint
        limits are what :meth:`actuator_metrics` measures against.
    nlp_allocation : NlpAllocation, optional
        The NLP allocation that flew it (None for the rules or a custom
        function): its exact reachable set classifies the samples
        (:meth:`classify_allocation`).
    """

    t: np.ndarray
    reference: np.ndarray
    attitude: np.ndarray
    rates: np.ndarray
    theta: np.ndarray
    theta_ref: np.ndarray
    psi: np.ndarray
    psi_ref: np.ndarray
    cog: np.ndarray
    cog_ref: np.ndarray
    torque: np.ndarray
    servo_voltage: np.ndarray
    servo_current: np.ndarray
    states: np.ndarray
    cog_alloc: np.ndarray
    alloc_failed: np.ndarray
    allocation: str = "nlp"
    reference_samples: np.ndarray | None = None
    backend: str = "casadi-vm"
    dt: float = field(default=1e-3)
    rotor_voltage: np.ndarray | None = None
    params: VehicleParams | None = None
    nlp_allocation: NlpAllocation | None = field(default=None, repr=False, compare=False)

    def __repr__(self) -> str:
        # The arrays run to tens of thousands of numbers: a repr says what the flight was and where it ended.
        ref = ", ".join(f"{a} {v:g}" for a, v in zip(("pitch", "roll", "yaw"), np.degrees(self.reference)))
        end = ", ".join(f"{a} {v:+.3f}" for a, v in zip(("pitch", "roll", "yaw"), np.degrees(self.attitude[-1])))
        return (f"<FlightResult: {self.t.size} samples over {self.t.size * self.dt:g} s at dt = {self.dt:g} s; "
                f"reference {ref} deg; final {end} deg; allocation {self.allocation} ({self.backend})>")

    @property
    def theta_dot(self) -> np.ndarray:
        """Joint rates (n, 8), rad/s; exactly 0 where a joint is held at rest."""
        return self.states[:, THETA_DOT]

    def default_tail_s(self) -> float:
        """The steady-state window: 2 s (:data:`DEFAULT_TAIL_S`), at most a quarter of the flight."""
        return min(DEFAULT_TAIL_S, 0.25 * float(self.t[-1] - self.t[0]))

    def metrics(self, *, tail_s: float | None = None) -> dict[str, StepMetrics]:
        """Step metrics of every axis with a non-zero reference (degrees, seconds).

        A yaw reference counts as its equivalent within 180 deg of the start
        (350 deg is the -10 deg the vehicle flies to).

        ``tail_s`` is the final window of the steady-state figures; default 2 s
        (two periods of the slowest stick-slip cycle seen, about 1 Hz), at most a
        quarter of the flight.
        """
        if tail_s is None:
            tail_s = self.default_tail_s()
        deg = np.degrees(self.attitude)
        ref = np.degrees(np.asarray(self.reference, dtype=float))
        # Yaw is flown the short way round (the controller wraps its error, and the attitude
        # here is unwrapped): the target is the reference's equivalent nearest the start.
        ref[2] = deg[0, 2] + (ref[2] - deg[0, 2] + 180.0) % 360.0 - 180.0
        out = {}
        for k, axis in enumerate(AXES):
            if self.reference[k] == 0:
                continue
            others = [(deg[:, j], ref[j]) for j in range(3) if j != k]
            out[axis] = step_metrics(self.t, deg[:, k], ref[k], others, tail_s=tail_s)
        return out

    def actuator_metrics(self, *, tail_s: float | None = None) -> ActuatorMetrics:
        """Servo and rotor effort over the steady-state window (:func:`lavctl.metrics.actuator_metrics`).

        ``tail_s`` defaults to the window of :meth:`metrics`; whole-flight peaks come with it.

        Raises
        ------
        ValueError
            If the result does not carry the vehicle's parameters (``params``).
        """
        if self.params is None:
            raise ValueError("actuator_metrics needs the FlightResult's params (the vehicle flown)")
        p = self.params
        servos = [p.servo.yaw] * 4 + [p.servo.roll] * 4
        leg = p.leg
        rotor = {} if self.rotor_voltage is None else {
            "psi": self.psi, "rotor_voltage": self.rotor_voltage, "rotor_supply_voltage": p.rotor.supply_voltage}
        return actuator_metrics(
            self.t, self.theta, self.theta_dot, self.servo_current, self.servo_voltage,
            resistance=[s.resistance for s in servos], supply_voltage=[s.supply_voltage for s in servos],
            lower_limit=[leg.yaw_min] * 4 + [leg.roll_min] * 4, upper_limit=[leg.yaw_max] * 4 + [leg.roll_max] * 4,
            tail_s=self.default_tail_s() if tail_s is None else tail_s, **rotor,
        )

    def classify_allocation(self, tol_m: float = REACH_TOL_M) -> AllocationClassification | None:
        """Each sample's allocation outcome (:func:`classify_allocation`), or None without an NLP allocation.

        The allocation's exact reachable set is built on the first call (well
        under a second; then cached per allocation).
        """
        if self.nlp_allocation is None:
            return None
        from .controllers.allocation.reachable import exact_reachable_set

        region = exact_reachable_set(self.nlp_allocation)
        return classify_allocation(region, self.cog_ref, self.cog_alloc, self.alloc_failed, tol_m)

    def allocation_summary(self) -> dict:
        """How often, why and by how much the allocated CoG missed the reference.

        Returns
        -------
        dict
            ``allocation``; ``failures`` (samples where the allocation fell back to
            the last angles) and ``failure_fraction``; ``miss_fraction`` (allocated
            CoG more than :data:`REACH_TOL_M` from the reference, whatever the
            reason) and ``max_shortfall_mm`` (the largest such miss);
            ``classification``. For an NLP allocation, decided by its exact
            reachable set (:meth:`classify_allocation`): ``outside_fraction``
            and ``max_outside_mm`` (references out of reach, and how far),
            ``not_converged_fraction`` and ``max_not_converged_mm`` (reachable
            references missed), ``outside_not_converged_fraction`` and
            ``max_outside_not_converged_mm`` (out of reach, and the allocation
            stopped short of the nearest point), and ``unreachable_fraction`` =
            ``outside_fraction``. Without one (the rules, a custom function)
            ``classification`` says so, those keys are None and
            ``unreachable_fraction`` is the ``miss_fraction``.
        """
        short = np.linalg.norm(self.cog_alloc - self.cog_ref, axis=1)
        summary = {
            "allocation": self.allocation,
            "failures": int(np.count_nonzero(self.alloc_failed)),
            "failure_fraction": float(np.mean(self.alloc_failed)),
            "miss_fraction": float(np.mean(short > REACH_TOL_M)),
            "max_shortfall_mm": float(np.nanmax(short) * 1e3) if np.isfinite(short).any() else float("nan"),
        }
        c = self.classify_allocation()
        if c is None:
            keys = ("outside_fraction", "max_outside_mm", "not_converged_fraction", "max_not_converged_mm",
                    "outside_not_converged_fraction", "max_outside_not_converged_mm")
            summary.update({
                "classification": f"not available: the {self.allocation!r} allocation has no exact reachable set "
                                  "(an NLP allocation has)",
                "unreachable_fraction": summary["miss_fraction"],
                **{k: None for k in keys},
            })
            return summary
        figures = c.to_dict()
        summary.update({
            "classification": "exact reachable set",
            "unreachable_fraction": figures["outside_fraction"],
            **{k: v for k, v in figures.items() if k not in ("failure_fraction",)},
        })
        return summary

    def columns(self) -> dict[str, np.ndarray]:
        """Signals by name, each with its unit (degrees for angles)."""
        cols = {"t_s": self.t}
        for k, axis in enumerate(AXES):
            cols[f"{axis}_ref_deg"] = np.full(self.t.size, math.degrees(self.reference[k]))
            cols[f"{axis}_deg"] = np.degrees(self.attitude[:, k])
        for k, axis in enumerate(AXES):
            cols[f"{axis}_rate_deg_s"] = np.degrees(self.rates[:, k])
        for j, name in enumerate(joint_signal_names()):
            cols[f"{name}_deg"] = np.degrees(self.theta[:, j])
            cols[f"{name.replace('theta', 'theta_ref')}_deg"] = np.degrees(self.theta_ref[:, j])
        for k, rotor in enumerate(("front", "rear")):
            cols[f"psi_{rotor}_rpm"] = self.psi[:, k] * 60 / (2 * math.pi)
            cols[f"psi_ref_{rotor}_rpm"] = self.psi_ref[:, k] * 60 / (2 * math.pi)
        for k, c in enumerate("xyz"):
            cols[f"cog_{c}_mm"] = self.cog[:, k] * 1e3
        for k, c in enumerate("xy"):
            cols[f"cog_ref_{c}_mm"] = self.cog_ref[:, k] * 1e3
        for k, c in enumerate("xy"):
            cols[f"cog_alloc_{c}_mm"] = self.cog_alloc[:, k] * 1e3
        cols["alloc_failed_flag"] = self.alloc_failed.astype(float)  # 1 where the last angles were kept
        for k, axis in enumerate(AXES):
            cols[f"torque_{axis}_N_m"] = self.torque[:, k]
        for j, name in enumerate(joint_signal_names()):
            leg_joint = name[len("theta_"):]
            cols[f"voltage_{leg_joint}_V"] = self.servo_voltage[:, j]
            cols[f"current_{leg_joint}_A"] = self.servo_current[:, j]
        if self.rotor_voltage is not None:
            for k, rotor in enumerate(("front", "rear")):
                cols[f"voltage_rotor_{rotor}_V"] = self.rotor_voltage[:, k]
        return cols

    def to_csv(self, path) -> Path:
        """Write one row per sample (header names each column with its unit), atomically."""
        return write_columns_csv(path, self.columns())


def _with_weights(nlp: NlpAllocation, weights):
    """``nlp`` as the controller calls an allocation, its weights the symbols ``weights`` (16: motion, nominal)."""
    def allocate(params, g_ref, theta_hat, theta_prev):
        return nlp(params, g_ref, theta_hat, theta_prev, weights=(weights[:8], weights[8:]))

    allocate.fore_aft_range = nlp.fore_aft_range  # the yaw torque limit follows the NLP's reach
    return allocate


class ClosedLoop:
    """The controller and plant of one vehicle, built once and flown many times.

    Parameters
    ----------
    vehicle : lavctl.Vehicle
    dt : float
        Control period, s.
    substeps : int
        Integration steps per control period.
    allocation : str, NlpAllocation or callable
        ``"nlp"`` (default: :class:`lavctl.controllers.allocation.nlp.NlpAllocation`
        with its default options and fast solver), ``"rule"`` (Eqs. 15-17), an
        ``NlpAllocation`` with options of your own, or any function with the
        allocation signature of :func:`lavctl.controllers.sampled.build_controller`.
    gains : lavctl.params.Gains, optional
        The gains flown where a flight names none. Default: the model file's (Table 3).
    compile : bool
        Compile with the system's C compiler where there is one.
    servo_rate_reference : bool
        Send the servos Eq. 6's reference rate from the change of the allocated
        angles (default: zero, as the paper).
    tunable_gains : bool
        Make the gains a run-time input of the compiled loop (default), so that
        ``fly(..., gains=...)`` and :meth:`with_gains` fly any gains with the one
        compile; False compiles ``gains`` in (kept for benchmarks and checks).
    tunable_params : sequence of str
        Physical parameters of the *plant* that are a run-time input of the
        compiled loop (default all of
        :data:`lavctl.dynamics.tunable.TUNABLE_PARAMETERS`), so that
        ``fly(..., params=...)`` flies a vehicle with other values of them with
        the one compile; ``()`` compiles every value in. The controller and
        allocation keep the vehicle's nominal values (the model they were tuned with).
    plant_params : lavctl.params.VehicleParams, optional
        The vehicle as it flies, where it differs from the controller's model
        (``vehicle.params``); default the same. Its values of ``tunable_params``
        are only the defaults of :meth:`fly`'s ``params``; the rest are compiled in.

    Attributes
    ----------
    nlp_allocation : NlpAllocation or None
        The NLP allocation flown (None for the rules or a custom function); its
        flights carry it, for their classification
        (:meth:`FlightResult.classify_allocation`).
    """

    def __init__(self, vehicle, *, dt: float = 1e-3, substeps: int = 1, allocation="nlp",
                 gains=None, compile: bool = True, servo_rate_reference: bool = False,
                 tunable_gains: bool = True, tunable_params=TUNABLE_PARAMETERS, plant_params=None):
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) \
                or not 1 <= substeps <= MAX_PLANT_SUBSTEPS:
            raise ValueError(f"substeps must be an integer from 1 to {MAX_PLANT_SUBSTEPS} (each adds a copy of the "
                             f"plant step to the generated code), got {substeps!r}")
        self.vehicle = vehicle
        self.dt = float(dt)
        params = vehicle.params
        self.nlp_allocation = allocation if isinstance(allocation, NlpAllocation) else None
        if isinstance(allocation, str):
            if allocation == "rule":
                alloc_fun = rule_allocation
            elif allocation == "nlp":
                alloc_fun = self.nlp_allocation = NlpAllocation(params)
            else:
                raise ValueError(f"allocation must be 'nlp', 'rule' or a callable, got {allocation!r}")
            self.allocation = allocation
        elif callable(allocation):
            alloc_fun, self.allocation = allocation, getattr(allocation, "__name__", "custom")
        else:
            raise ValueError(f"allocation must be 'nlp', 'rule' or a callable, got {allocation!r}")
        self.parameter_names = tuple(tunable_params)
        unknown = sorted(set(self.parameter_names) - set(TUNABLE_PARAMETERS))
        if unknown or len(set(self.parameter_names)) != len(self.parameter_names):
            raise ValueError(f"tunable_params must be distinct names from TUNABLE_PARAMETERS, got {unknown or 'repeats'}")
        self._plant_base = params if plant_params is None else plant_params
        if not isinstance(self._plant_base, VehicleParams):
            raise ValueError(f"plant_params must be a lavctl.params.VehicleParams, got {plant_params!r}")
        if self.parameter_names:
            plant_params, p_sym = symbolic_params(self._plant_base, self.parameter_names)
        else:
            plant_params, p_sym = self._plant_base, ca.SX(0, 1)
        self.plant = build_plant(plant_params)
        # The NLP allocation's weights (motion, nominal; 8 each) are run-time inputs too (with the plant's).
        self._weights_sym = ca.SX.sym("allocation_weights", 16) if self.nlp_allocation is not None \
            and tunable_params else None
        #: The NLP allocation's default run-time weights (motion, nominal), or None where they are compiled in.
        self.allocation_weights = None
        if self._weights_sym is not None:
            nlp = self.nlp_allocation
            self.allocation_weights = (np.array(nlp.setup.motion_weight, dtype=float),
                                       np.array(nlp.setup.nominal_weight, dtype=float))
            alloc_fun = _with_weights(nlp, self._weights_sym)
        self.gains = params.gains if gains is None else gains
        self.servo_rate_reference = bool(servo_rate_reference)
        self.tunable_gains = bool(tunable_gains)
        controller = build_controller(params, gains=self.gains, allocation=alloc_fun, dt=self.dt,
                                      servo_rate_reference=self.servo_rate_reference,
                                      tunable_gains=self.tunable_gains)
        advance = build_deferred_step(self.plant, dt=self.dt, substeps=substeps, parameters=p_sym)
        self._etd = advance.etd
        etd_sym = ca.SX(0, 1) if self._etd.symbols is None else self._etd.symbols
        w_sym = ca.SX(0, 1) if self._weights_sym is None else self._weights_sym
        plant_in = [ca.vertcat(p_sym, etd_sym, w_sym)] if self.parameter_names else []
        self.n_plant_inputs = plant_in[0].numel() if plant_in else 0
        # Hover trim of the plant as it is (its masses and rotor coefficients), once per flight.
        cog_x = build_mass_properties(plant_params).cog(ca.SX.zeros(2, 4))[0]
        weight, t_front, t_rear = hover_thrusts(plant_params, cog_x)
        trims = [rotor_trim(plant_params.rotor, t) for t in (t_front, t_rear)]
        self._trim = ca.Function("hover_trim", [p_sym], [ca.vertcat(t_front, t_rear), *(
            ca.vertcat(trims[0][k], trims[1][k]) for k in range(4)), cog_x])

        # Carried from sample to sample: the state before its stop impulse, and the
        # joints to stop and to keep at rest (the impulse is deferred to share work).
        carried = ca.SX.sym("carried", N_CARRIED)
        stop, fixed = carried[N_STATES:N_STATES + 8], carried[N_STATES + 8:N_STATES + 16]
        theta_prev = carried[N_STATES + 16:N_STATES + 24]
        rates_prev = carried[N_STATES + 24:]
        x = apply_stops(self.plant, carried[:N_STATES], stop, fixed)
        ref = ca.SX.sym("ref", 3)
        gain_in = [ca.SX.sym("gains", N_GAINS)] if self.tunable_gains else []
        u, att, rates, torque, g_ref, _, _, g_alloc, failed, rates_f = controller(x, ref, theta_prev, rates_prev,
                                                                                    *gain_in)
        x_next, stop_next, fixed_next = advance(x, fixed, u)
        theta = ca.reshape(x[7:15], 4, 2).T  # rows yaw, roll (x holds yaw x 4, then roll x 4)
        # The CoG and voltages logged are the plant's, as it is.
        cog = build_mass_properties(plant_params).cog(theta) if plant_params is not params \
            else vehicle.mass_properties.cog(theta)
        servos = [plant_params.servo.yaw] * 4 + [plant_params.servo.roll] * 4
        volts = ca.vertcat(*[pd_voltage(servos[j], x[7 + j], x[21 + j], u[j], u[8 + j]) for j in range(8)])
        # The speed controller's voltage at the sample, as the plant's first stage sees it.
        rotor_volts = ca.vertcat(*[speed_controller_voltage(plant_params.rotor, u[16 + k], x[29 + k]) for k in range(2)])
        diag = ca.vertcat(x, u, att, rates, torque, g_ref, cog, volts, g_alloc, failed, rotor_volts)
        self.n_diag = diag.shape[0]
        carried_next = ca.vertcat(x_next, stop_next, fixed_next, u[:8], rates_f)
        loop = ca.Function("lavctl_closed_loop", [carried, ref, *gain_in, *plant_in], [carried_next, diag],
                           ["carried", "ref", *(["gains"] if gain_in else []), *(["plant"] if plant_in else [])],
                           ["carried_next", "y"], {"cse": True})
        xs = ca.SX.sym("x", N_STATES)
        self._rates = ca.Function("rates_pry", [xs], [attitude_rates_pry(xs[QUAT], xs[OMEGA_B])])
        self.step_function = loop  # one period: (carried, ref[, gains][, plant]) -> (carried_next, sample)
        chunk = loop.mapaccum("lavctl_flight", CHUNK)
        self._chunk, self.backend = (compile_function(chunk) if compile else (chunk, "casadi-vm"))
        self._batch_functions: dict[tuple[int, int], ca.Function] = {}  # (flights, threads) -> mapped chunk

    def with_gains(self, gains) -> "ClosedLoop":
        """This loop flying ``gains`` by default, sharing its compiled code (no compile).

        Raises
        ------
        ValueError
            If the loop was built with ``tunable_gains=False``.
        """
        self._gain_block(gains)  # refuses before copying
        other = copy.copy(self)
        other.gains = gains
        return other

    def _gain_block(self, gains) -> np.ndarray:
        """The (CHUNK, N_GAINS) run-time gain input of one chunk: the same gains at every sample."""
        if gains is not None and not self.tunable_gains and gains != self.gains:
            raise ValueError("this loop has its gains compiled in (tunable_gains=False); build one with "
                             "tunable_gains=True to fly other gains")
        vector = np.asarray(gain_vector(self.gains if gains is None else gains, self.dt), dtype=float)
        if not np.all(np.isfinite(vector)):  # negative gains stay allowed: a deliberately unstable loop flies
            raise ValueError(f"gains must be finite, got {gains!r}")
        return np.ascontiguousarray(np.broadcast_to(vector, (CHUNK, N_GAINS)))

    def _weights(self, weights) -> np.ndarray:
        """The NLP allocation's run-time weights: (motion, nominal), each a number or 8, per rad^2."""
        if self._weights_sym is None:
            if weights is not None:
                raise ValueError("allocation_weights need the NLP allocation with tunable parameters; this loop "
                                 f"flies {self.allocation!r} with its values compiled in")
            return np.zeros(0)
        if weights is None:
            weights = self.allocation_weights
        try:
            motion, nominal = weights
        except (TypeError, ValueError):
            raise ValueError(f"allocation_weights must be (motion, nominal), each a number or 8, got {weights!r}") \
                from None
        return np.concatenate(check_weights(motion, nominal))  # the checks AllocationOptions' weights get

    def _physical(self, params, weights=None) -> tuple[VehicleParams, np.ndarray]:
        """The plant parameters flown and the run-time input vector that says them (empty if compiled in).

        Raises
        ------
        ValueError
            If ``params`` differ from the loop's vehicle in a value that is compiled in.
        """
        nominal = self._plant_base
        if params is None or params is nominal:
            params = nominal
        else:
            if not isinstance(params, VehicleParams):
                raise ValueError(f"params must be a lavctl.params.VehicleParams, got {type(params).__name__}")
            fixed = with_values(params, {n: nominal_value(nominal, n) for n in self.parameter_names})
            if params.gains != nominal.gains:
                raise ValueError("params carry other gains than the loop's vehicle; the plant's params do not set "
                                 "the gains flown: give them as gains=")
            for section in ("environment", "body", "leg", "servo", "rotor"):
                if getattr(fixed, section) != getattr(nominal, section):
                    raise ValueError(f"params differ from the loop's vehicle in {section}.* values that are compiled "
                                     f"in; vary only tunable_params ({len(self.parameter_names)} names)")
        w = self._weights(weights)
        if not self.parameter_names:
            return params, np.zeros(0)
        values = np.array(value_vector(params, self.parameter_names), dtype=float)
        if not np.all(np.isfinite(values)):
            raise ValueError("plant parameters must be finite")
        return params, np.concatenate([values, self._etd.values(values), w])

    def hover(self, params=None) -> dict:
        """The plant's hover trim for ``params`` (default the vehicle's): thrust (N), speed (rad/s), rpm,
        current (A) and voltage (V) of the front and rear rotor, from the one compiled trim.

        Raises
        ------
        lavctl.errors.ModelFileError
            If a rotor would need more than the supply to hover, or the CoG is not between the rotors.
        """
        params, inputs = self._physical(params)
        p = inputs[:len(self.parameter_names)]
        thrust, speed, rpm, current, voltage, cog_x = (np.asarray(v, dtype=float).ravel() for v in self._trim(p))
        check_hover_thrusts(params, thrust, float(cog_x[0]))  # the checks every command's trim makes
        check_hover_supply(params, voltage, current, rpm)
        return {"thrust": thrust, "speed": speed, "rpm": rpm, "current": current, "voltage": voltage}

    def initial_state(self, params=None) -> np.ndarray:
        """Hover trim: level, legs at 0 and at rest, rotors at their trim speed and current.

        ``params`` (default the vehicle's) is the plant flown (see :meth:`fly`).
        """
        if (params is None or params is self.vehicle.params) and self._plant_base is self.vehicle.params:
            trim = self.vehicle.hover_trim()  # its checks and warnings, as every command relies on them
            speed, current = trim.speed, trim.current
        else:
            trim = self.hover(params)
            speed, current = trim["speed"], trim["current"]
        x0 = np.zeros(N_STATES)
        x0[QUAT] = (1.0, 0.0, 0.0, 0.0)
        x0[29:31] = speed
        x0[39:41] = current
        return x0

    def fly(self, reference, duration: float, *, x0=None,
            progress: Callable[[float], None] | None = None, gains=None, params=None,
            allocation_weights=None) -> FlightResult:
        """Fly a constant attitude reference from hover.

        Parameters
        ----------
        reference : array_like (3,)
            (pitch, roll, yaw), rad; the step is applied at t = 0.
        duration : float
            s.
        x0 : array_like (41,), optional
            Initial state; default :meth:`initial_state`.
        progress : callable, optional
            Called with the fraction done after each chunk of samples.
        gains : lavctl.params.Gains, optional
            The gains to fly (default the loop's ``gains``); no compile.
        params : lavctl.params.VehicleParams, optional
            The plant flown, default the vehicle's; it may differ from the
            vehicle only in ``tunable_params`` (no compile), e.g.
            ``lavctl.dynamics.tunable.with_values(vehicle.params, {"body.mass": 0.9})``.
            The controller keeps the vehicle's nominal model.
        allocation_weights : (motion, nominal), optional
            The NLP allocation's weights, each a number or 8 (per joint), per
            rad^2; default its options' (:class:`AllocationOptions`); no compile.

        Raises
        ------
        SimulationError
            If the state becomes non-finite, the pitch nears +-90 deg or the roll
            passes +-80 deg (:data:`PITCH_LIMIT_RAD`, :data:`ROLL_LIMIT_RAD`).
        """
        ref = np.asarray(reference, dtype=float)
        if ref.shape != (3,) or not np.all(np.isfinite(ref)):
            raise ValueError(f"reference must be three finite angles (pitch, roll, yaw) in rad, got {reference!r}")
        if abs(ref[0]) >= PITCH_LIMIT_RAD:
            raise ValueError(
                f"pitch reference {math.degrees(ref[0]):g} deg is at or beyond the {math.degrees(PITCH_LIMIT_RAD):g} deg "
                "limit of the Z-Y-X attitude (singular at 90 deg)"
            )
        if abs(ref[1]) >= ROLL_LIMIT_RAD:
            raise ValueError(
                f"roll reference {math.degrees(ref[1]):g} deg is at or beyond the {math.degrees(ROLL_LIMIT_RAD):g} deg "
                "limit of the flight envelope (the thrust no longer holds the height)"
            )
        if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
            raise ValueError(f"duration must be a positive finite number of seconds, got {duration!r}")
        if duration < self.dt * (1 - 1e-9):
            raise ValueError(f"duration {duration:g} s is shorter than one control period ({self.dt:g} s)")
        check_samples(duration, self.dt)  # before any array is made
        n = max(1, int(round(duration / self.dt)))
        return self._fly(np.broadcast_to(ref, (n, 3)), x0, progress, ref, gains=gains, params=params,
                         weights=allocation_weights)

    def fly_trajectory(self, references, *, x0=None, progress: Callable[[float], None] | None = None,
                       gains=None, params=None, allocation_weights=None) -> FlightResult:
        """Fly a reference that changes from sample to sample.

        Parameters
        ----------
        references : array_like (n, 3)
            (pitch, roll, yaw) reference of each sample, rad; one sample per ``dt``.
        gains : lavctl.params.Gains, optional
            The gains to fly (default the loop's ``gains``); no compile.
        params : lavctl.params.VehicleParams, optional
            The plant flown (see :meth:`fly`).
        allocation_weights : (motion, nominal), optional
            As for :meth:`fly`.

        Returns
        -------
        FlightResult
            With ``reference`` the last sample's and ``reference_samples`` all of them.
        """
        refs = np.asarray(references, dtype=float)
        if refs.ndim != 2 or refs.shape[1] != 3 or refs.shape[0] < 1 or not np.all(np.isfinite(refs)):
            raise ValueError(f"references must be an (n, 3) array of finite angles in rad, got shape {refs.shape}")
        if np.max(np.abs(refs[:, 0])) >= PITCH_LIMIT_RAD:
            raise ValueError(f"a pitch reference reaches the {math.degrees(PITCH_LIMIT_RAD):g} deg limit")
        if np.max(np.abs(refs[:, 1])) >= ROLL_LIMIT_RAD:
            raise ValueError(f"a roll reference reaches the {math.degrees(ROLL_LIMIT_RAD):g} deg limit")
        return self._fly(refs, x0, progress, refs[-1].copy(), reference_samples=refs.copy(), gains=gains,
                         params=params, weights=allocation_weights)

    def _fly(self, refs_all: np.ndarray, x0, progress, ref, reference_samples=None, gains=None,
             params=None, weights=None) -> FlightResult:
        n = refs_all.shape[0]
        gain_block = self._gain_block(gains)
        params, plant_values = self._physical(params, weights)
        x = self.initial_state(params) if x0 is None else np.asarray(x0, dtype=float).copy()
        if x.shape != (N_STATES,) or not np.all(np.isfinite(x)):
            raise ValueError(f"x0 must be {N_STATES} finite numbers, got shape {x.shape}")
        # Nothing to stop at the start; joints with a zero rate start at rest.
        # The allocation's first warm start is the legs' initial pose; the
        # derivative filters start settled at the initial rates.
        rates0 = np.asarray(self._rates(x)).ravel()
        carried = np.concatenate([x, np.zeros(8), (x[THETA_DOT] == 0).astype(float), x[THETA], rates0])
        # CasADi stores matrices column-major, so an (n_out, CHUNK) output is a
        # C-ordered (CHUNK, n_out) array: the chunk writes its samples straight
        # into rows of `samples` through a buffer, with no DM conversion (which
        # cost a tenth of the VM's run time).
        n_chunks = -(-n // CHUNK)
        samples = np.empty((n_chunks * CHUNK, self.n_diag))
        carried_out = np.empty((CHUNK, N_CARRIED))
        refs = np.zeros((CHUNK, 3))
        buf, evaluate = self._chunk.buffer()
        buf.set_arg(1, memoryview(refs))
        if self.tunable_gains:
            buf.set_arg(2, memoryview(gain_block))
        if self.parameter_names:
            plant_block = np.ascontiguousarray(np.broadcast_to(plant_values, (CHUNK, plant_values.size)))
            buf.set_arg(2 + self.tunable_gains, memoryview(plant_block))
        buf.set_res(0, memoryview(carried_out))
        for start in range(0, n, CHUNK):
            stop = min(start + CHUNK, n)
            refs[: stop - start] = refs_all[start:stop]
            buf.set_arg(0, memoryview(carried))
            buf.set_res(1, memoryview(samples[start:start + CHUNK]))
            evaluate()
            m = stop - start
            self._check(carried_out[:m, :N_STATES].T, start)
            carried = carried_out[m - 1].copy()
            if progress is not None:
                progress(stop / n)
        samples = samples[:n]
        return self._result(samples[:, :N_STATES], samples[:, N_STATES:], ref, reference_samples, params)

    def fly_batch(self, references, duration: float, *, gains=None, params=None,
                  threads: int = 2) -> list[FlightResult]:
        """Fly many constant references, gain sets and plants at once, across ``threads`` threads.

        The compiled chunk is mapped over the flights (CasADi ``map`` with
        ``"thread"``), so one call into the compiled code advances every flight by a
        chunk; each flight is, bit for bit, the one :meth:`fly` flies. Sweeps
        (:mod:`lavctl.exploration`) fly their cases in worker processes instead,
        which also survive a crash and take cases of different durations; this is
        for a batch inside one process.

        Parameters
        ----------
        references : array_like (n, 3)
            (pitch, roll, yaw) reference of each flight, rad.
        duration : float
            s, the same for every flight.
        gains : sequence of n lavctl.params.Gains, optional
            Default the loop's gains for every flight.
        params : sequence of n lavctl.params.VehicleParams, optional
            The plant of each flight (see :meth:`fly`); default the vehicle's.
        threads : int
            Threads the map runs on.

        Raises
        ------
        SimulationError
            If any flight diverges or leaves the envelope (the first one found, by index).
        """
        refs = np.asarray(references, dtype=float)
        if refs.ndim != 2 or refs.shape[1] != 3 or refs.shape[0] < 1 or not np.all(np.isfinite(refs)):
            raise ValueError(f"references must be an (n, 3) array of finite angles in rad, got shape {refs.shape}")
        m = refs.shape[0]
        gains = [None] * m if gains is None else list(gains)
        if len(gains) != m:
            raise ValueError(f"give one gain set per flight: {m} references, {len(gains)} gain sets")
        params = [None] * m if params is None else list(params)
        if len(params) != m:
            raise ValueError(f"give one parameter set per flight: {m} references, {len(params)} parameter sets")
        physical = [self._physical(p) for p in params]
        if not (isinstance(threads, int) and threads >= 1):
            raise ValueError(f"threads must be a positive integer, got {threads!r}")
        check_samples(duration, self.dt)
        n = max(1, int(round(duration / self.dt)))
        key = (m, threads)
        if key not in self._batch_functions:
            self._batch_functions[key] = self._chunk.map(m, "thread", threads)
        batch = self._batch_functions[key]
        rows = []
        for p, _ in physical:
            x = self.initial_state(p)
            rates0 = np.asarray(self._rates(x)).ravel()
            rows.append(np.concatenate([x, np.zeros(8), (x[THETA_DOT] == 0).astype(float), x[THETA], rates0]))
        carried = np.stack(rows)
        # Column-major (rows, CHUNK * m) inputs and outputs are C-ordered (m, CHUNK, rows) arrays.
        refs_in = np.ascontiguousarray(np.repeat(refs[:, None, :], CHUNK, axis=1))
        gains_in = np.stack([self._gain_block(g) for g in gains])
        carried_out = np.empty((m, CHUNK, N_CARRIED))
        chunk_out = np.empty((m, CHUNK, self.n_diag))
        n_chunks = -(-n // CHUNK)
        samples = np.empty((m, n_chunks * CHUNK, self.n_diag))
        buf, evaluate = batch.buffer()
        buf.set_arg(1, memoryview(refs_in))
        if self.tunable_gains:
            buf.set_arg(2, memoryview(gains_in))
        if self.parameter_names:
            plant_in = np.ascontiguousarray(np.stack([np.broadcast_to(v, (CHUNK, v.size)) for _, v in physical]))
            buf.set_arg(2 + self.tunable_gains, memoryview(plant_in))
        buf.set_res(0, memoryview(carried_out))
        buf.set_res(1, memoryview(chunk_out))
        for start in range(0, n, CHUNK):
            k = min(start + CHUNK, n) - start
            buf.set_arg(0, memoryview(carried))
            evaluate()
            samples[:, start:start + CHUNK] = chunk_out
            for i in range(m):
                self._check(carried_out[i, :k, :N_STATES].T, start)
            carried = np.ascontiguousarray(carried_out[:, k - 1])
        return [self._result(samples[i, :n, :N_STATES], samples[i, :n, N_STATES:], refs[i].copy(), None,
                             physical[i][0]) for i in range(m)]

    def _check(self, xs: np.ndarray, start: int) -> None:
        bad = ~np.all(np.isfinite(xs), axis=0)
        if bad.any():
            k = int(np.argmax(bad))
            names = [STATE_NAMES[i] for i in np.flatnonzero(~np.isfinite(xs[:, k]))][:4]
            raise SimulationError(
                f"simulation diverged at t = {(start + k + 1) * self.dt:.3f} s: non-finite {', '.join(names)}"
            )
        q = xs[3:7]
        pitch = np.arcsin(np.clip(2 * (q[0] * q[2] - q[1] * q[3]), -1.0, 1.0))
        roll = np.arctan2(2 * (q[2] * q[3] + q[0] * q[1]), 1 - 2 * (q[1] ** 2 + q[2] ** 2))
        for name, angle, limit, why in (
                ("pitch", pitch, PITCH_LIMIT_RAD, "is near the Z-Y-X singularity at 90 deg"),
                ("roll", roll, ROLL_LIMIT_RAD, f"is beyond {math.degrees(ROLL_LIMIT_RAD):g} deg "
                                               "(the thrust no longer holds the height)")):
            over = np.abs(angle) > limit
            if over.any():
                k = int(np.argmax(over))
                raise SimulationError(f"attitude left the flight envelope at t = {(start + k + 1) * self.dt:.3f} s: "
                                      f"{name} {math.degrees(angle[k]):.1f} deg {why}")

    def _result(self, states, diags, ref, reference_samples=None, params=None) -> FlightResult:
        params = self._plant_base if params is None else params
        n = states.shape[0]
        u = diags[:, :18]
        attitude = diags[:, 18:21].copy()
        attitude[:, 2] = np.unwrap(attitude[:, 2])  # yaw is continuous across +-180 deg
        psi, psi_ref = states[:, 29:31], u[:, 16:18]
        return FlightResult(
            t=np.arange(n) * self.dt,
            reference=ref,
            attitude=attitude,
            rates=diags[:, 21:24],
            theta=states[:, 7:15],
            theta_ref=u[:, :8],
            psi=psi,
            psi_ref=psi_ref,
            cog=diags[:, 29:32],
            cog_ref=diags[:, 27:29],
            torque=diags[:, 24:27],
            servo_voltage=diags[:, 32:40],
            servo_current=states[:, 31:39],
            states=states,
            cog_alloc=diags[:, 40:42],
            alloc_failed=diags[:, 42] > 0.5,
            reference_samples=reference_samples,
            allocation=self.allocation,
            backend=self.backend,
            dt=self.dt,
            rotor_voltage=diags[:, 43:45],
            params=params,
            nlp_allocation=self.nlp_allocation,
        )


def simulate(vehicle, *, reference=None, pattern: int | None = None, duration: float = 5.0,
             dt: float = 1e-3, allocation="nlp", gains=None, progress=None, compile: bool = True) -> FlightResult:
    """Fly one attitude step with the paper's controller.

    Give either ``pattern`` (1-8, Table 4) or ``reference`` ((pitch, roll, yaw) in
    rad). Builds the closed loop on every call; scripts that fly many times
    should make one :class:`ClosedLoop` and call its ``fly``. ``gains``
    (:class:`lavctl.params.Gains`) default to the model file's (Table 3).
    """
    if (pattern is None) == (reference is None):
        raise ValueError("give exactly one of pattern (1-8) or reference")
    if pattern is not None:
        if pattern not in TABLE4:
            raise ValueError(f"unknown pattern {pattern!r}: Table 4 has patterns 1-8")
        reference = np.radians(TABLE4[pattern])
    loop = ClosedLoop(vehicle, dt=dt, allocation=allocation, gains=gains, compile=compile)
    return loop.fly(reference, duration, progress=progress)
