"""The servo model of the fit: its parameters' names, one control period with every input symbolic,
and the forward sensitivities rolled out in compiled chunks of control periods.

* **Names.** :data:`SYMBOLS` maps the parameters a fit may free (the servo's
  fields, J_leg and the roll joint's gravity moment) to the paper's symbols;
  :func:`parse_free` reads user spellings.
* **Model.** :func:`lavctl.dynamics.servo.symbolic_period` is the single-leg servo
  (Eqs. 1-6, stick-slip friction with located
  break-away and stop) over one control period, with every model input a
  symbol, so one CasADi Function serves every model file and starting point.
* **Sensitivities.** Forward sensitivities ``S = dx/dp`` are carried through
  every substep alongside the state (``jtimes`` of the period map) and
  rolled out ``_CHUNK`` control periods per call of one compiled Function
  (cached on disk), reused for every experiment and iteration.
"""

from __future__ import annotations

import difflib
import functools

import casadi as ca
import numpy as np

from ..dynamics.servo import held_period, switched_substep, symbolic_period, symbolic_substep
from ..errors import LavctlError

__all__ = ["SYMBOLS", "INERTIA", "GRAVITY", "MAX_DELAY_S", "parse_free"]

#: Parameters a fit may free, by field name, with the symbols of Eqs. 1-6: the servo's,
#: J_leg of Eq. 5 (``"inertia"``: the links' inertia about the joint plus the armature) and
#: the roll joint's gravity moment G (the torque is -G cos(theta); from the leg's masses).
SYMBOLS = {
    "kt": "Kt", "ke": "Ke", "ksp": "Ksp", "ksd": "Ksd", "a1": "a1", "a2": "a2", "a3": "a3",
    "inertia": "J", "gravity_moment": "G",
}
#: Other accepted spellings.
_ALIASES = {"j_leg": "inertia", "jleg": "inertia"}
INERTIA = "inertia"
GRAVITY = "gravity_moment"
# MODEL_INPUTS (lavctl.dynamics.servo) ends with INERTIA and GRAVITY: the model Function's last two inputs.
#: Control periods per call of the compiled rollout (:func:`rollout_sensitivities`).
_CHUNK = 1000
#: Largest clock offset between video and log a fit with ``fit_delay`` can represent, s.
MAX_DELAY_S = 0.2


def parse_free(names) -> tuple[str, ...]:
    """Field names of the free parameters from user spellings (``"Kt"``, ``"ksp"``), in the given order.

    Raises
    ------
    LavctlError
        For an unknown or repeated name; the message lists the valid ones.
    """
    lookup = {k.lower(): k for k in SYMBOLS} | {v.lower(): k for k, v in SYMBOLS.items()} | _ALIASES
    out: list[str] = []
    for raw in names:
        name = raw.strip()
        key = lookup.get(name.lower())
        if key is None:
            close = difflib.get_close_matches(name, list(SYMBOLS.values()), n=1, cutoff=0.5)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise LavctlError(f"unknown servo parameter {name!r}{hint}; choose from {', '.join(SYMBOLS.values())}")
        if key in out:
            raise LavctlError(f"servo parameter {SYMBOLS[key]!r} is listed twice")
        out.append(key)
    if not out:
        raise LavctlError("no free parameters: name at least one of " + ", ".join(SYMBOLS.values()))
    return tuple(out)


# ---------------------------------------------------------------------------
# the model with its sensitivities (symbolic construction, built once)


@functools.lru_cache(maxsize=None)
def sensitivity_chunk(n_substeps: int, dt: float, seeds: tuple[tuple[int, ...], ...],
                       compiled: bool = True) -> tuple[ca.Function, str]:
    """``(z0, U, p) -> Z``: ``_CHUNK`` control periods of the state and its sensitivities.

    ``z = (x, vec(S))`` with ``S = dx/dw`` (3 x (len(seeds) + 1)). Direction d
    moves the model inputs ``p[seeds[d]]`` together, one unit each (a tied
    pair such as Ke = Kt is one direction); the last direction is carried in
    the initial ``S`` alone (the initial angle). The seeds are constants, so
    CasADi drops what does not depend on them; the parameter values are
    inputs, so one compiled Function serves every model file and starting point.
    """
    from ..codegen import compile_function

    tag = "_".join("".join(f"{k:x}" for k in inputs) for inputs in seeds)
    name = f"servo_sensitivity_{n_substeps}_{round(dt * 1e6)}us_{tag}"
    if not compiled:
        return _sensitivity_step(n_substeps, dt, seeds, fold=False).mapaccum(name, _CHUNK), "casadi-vm (asked for)"
    # -O2: runs 1.3x faster than -O1; compiled once, cached on disk.
    chunk, backend = compile_function(_sensitivity_step(n_substeps, dt, seeds, fold=True).mapaccum(name, _CHUNK),
                                      flags=("-O2",))
    if backend.startswith("casadi-vm"):  # no library: the virtual machine runs the unrolled period faster (1.3x)
        chunk = _sensitivity_step(n_substeps, dt, seeds, fold=False).mapaccum(name, _CHUNK)
    return chunk, backend


def _sensitivity_step(n_substeps: int, dt: float, seeds, *, fold: bool) -> ca.Function:
    """``(z, u, p) -> z``: one control period of the state and its sensitivities (see :func:`sensitivity_chunk`).

    With ``fold``, one substep with its sensitivities is folded ``n_substeps`` times: generated
    C then holds one substep and a loop, so its size and compile time do not grow with dt
    (unrolled, they grew by 0.33 MB and 2 s per substep), and it runs 1.6x faster. The folded
    substep computes its common case first (a held joint that does not break away, or a
    sliding one that does not stop: one RK4 step with its sensitivities) and the whole
    substep, seven RK4 steps, only where that case does not hold (a short-circuit switch),
    which runs a fit 4x faster with bit-identical estimates and standard errors (10 s roll
    and yaw step experiments: 6.8 s -> 1.6 s and 5.2 s -> 1.3 s; see
    :func:`lavctl.dynamics.servo.substep_expressions`). Without ``fold``, the substeps are
    unrolled into one SX graph, which CasADi's virtual machine runs faster. The chain rule
    through the substeps is exact either way: each substep propagates ``S = dx/dw`` with
    the same constant seed of the parameters.
    """
    n_dir = len(seeds) + 1
    s = ca.SX.sym("S", 3, n_dir)
    if not fold:
        p, x, u, x_next = symbolic_period(n_substeps, dt)
        seed = _seed_matrix(p, seeds)
        z = ca.vertcat(x, ca.vec(s))
        return ca.Function("servo_sensitivity_step", [z, u, p], [_with_sensitivities(x_next, x, p, s, seed)],
                           {"cse": True})
    p, x, u, full, fast, ok = symbolic_substep(dt / n_substeps)
    seed = _seed_matrix(p, seeds)
    z = ca.vertcat(x, ca.vec(s))
    substep = switched_substep("servo_sensitivity_substep", [z, u, p], _with_sensitivities(full, x, p, s, seed),
                               _with_sensitivities(fast, x, p, s, seed), ok)
    return held_period(substep, n_substeps, "servo_sensitivity_period")


def _seed_matrix(p, seeds) -> np.ndarray:
    """The constant seed ``dp/dw``: direction d moves the model inputs ``seeds[d]`` one unit each."""
    seed = np.zeros((p.numel(), len(seeds) + 1))
    for d, inputs in enumerate(seeds):
        seed[list(inputs), d] = 1.0
    return seed


def _with_sensitivities(x_next, x, p, s, seed):
    """``(x_next, vec(dx_next/dw))`` by forward sensitivities through ``(x, p)`` seeded ``(S, dp/dw)``."""
    s_next = ca.jtimes(x_next, ca.vertcat(x, p), ca.vertcat(s, ca.DM(seed)))
    return ca.vertcat(x_next, ca.vec(s_next))


def rollout_sensitivities(chunk: ca.Function, p, z0, theta_ref, omega_ref) -> np.ndarray:
    """States and sensitivities at every grid time (column k at ``k dt``; column 0 is ``z0``).

    The chunk reads and writes NumPy buffers (``Function.buffer``): converting each chunk's
    output DM to an array cost a fifth of a fit's evaluations (1.2 ms per chunk of 1000 periods).
    """
    n = theta_ref.size
    z = np.array(z0, dtype=float)
    out = np.empty((z.size, n + 1))
    out[:, 0] = z
    # CasADi's matrices are column-major: a (rows, cols) argument is a C-ordered (cols, rows) array.
    inputs = np.zeros((-(-n // _CHUNK) * _CHUNK, 3))
    inputs[:n, 0], inputs[:n, 1] = theta_ref, omega_ref
    inputs[n:] = inputs[n - 1]  # the padding holds the last input
    # mapaccum maps its other inputs: the parameters, one column per period.
    params = np.ascontiguousarray(np.broadcast_to(np.asarray(p, dtype=float).ravel(), (_CHUNK, np.size(p))))
    result = np.empty((_CHUNK, z.size))
    buf, evaluate = chunk.buffer()
    buf.set_arg(0, memoryview(z))
    buf.set_arg(2, memoryview(params))
    buf.set_res(0, memoryview(result))
    for start in range(0, n, _CHUNK):
        stop = min(start + _CHUNK, n)
        buf.set_arg(1, memoryview(inputs[start:start + _CHUNK]))
        evaluate()
        out[:, start + 1 : stop + 1] = result[: stop - start].T
        z[:] = out[:, stop]
    return out
