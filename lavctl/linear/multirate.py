"""The servos' command frames in the sampled loops: a loop that updates its plant's input every N periods.

A servo that takes a new reference once per PWM frame (:class:`lavctl.params.ServoPwm`),
every ``N`` control periods, holds the controller's command of the frame's first
period for ``N`` periods while the controller goes on reading the sensors every
period. That loop is periodic, not time-invariant; *lifted* to the frame it is
exactly time-invariant again (Bamieh and Pearson's lifting; Chen and Francis,
*Optimal Sampled-Data Control Systems*, ch. 8):

- the plant, from the held command to the ``N`` samples of its outputs in the frame
  (:func:`lift_plant`): ``x[m+1] = A^N x[m] + (sum_j A^j B) u[m]``,
  ``y_i = C A^i x[m] + C (sum_{j<i} A^j B) u[m]``;
- the controller, from those ``N`` samples to the command sent at the next frame
  (:func:`lift_controller`): its state runs every period, its output is read at the
  frame's first.

The loop of the two is a single-input single-output system at the frame's period
whose gain and phase margins are the frame loop's exactly: a gain ``k`` on the
controller is stable in the periodic loop if and only if it is in the lifted one
(:func:`periodic_spectral_radius` computes the periodic loop's own monodromy, the
independent check). Frequencies run to the frame's Nyquist, ``pi / (N dt)``.

A plant lifted so carries ``N`` samples of each output: :func:`frame_periods` reads
``N`` back from its output count, and :func:`lift_controller` takes a controller to
the same frame, so a loop built from a lifted plant is lifted throughout.

A loop whose command also moves the rotors (the yaw axis's torque, and the loop at
the actuators), which the flight commands every period, has two rates: lifted, it is
a loop of ``N`` inputs, not one. Holding the rotors for the frame as well would make
it single-rate but is not the flight: it cuts Table 3's yaw's stable gain range
four-fold (:func:`periodic_spectral_radius` measures it; tests/test_servo_pwm.py).
Such loops are refused (:func:`lavctl.linear.model.check_single_rate`) until the
two-rate loop is modelled.
"""

from __future__ import annotations

import control
import numpy as np

__all__ = ["lift_plant", "lift_controller", "frame_periods", "periodic_spectral_radius"]


def _matrices(sys):
    return tuple(np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))


def lift_plant(sys: control.StateSpace, n: int) -> control.StateSpace:
    """``sys`` (sampled at ``dt``) with its inputs held for ``n`` periods, lifted to the frame ``n dt``.

    Inputs: as ``sys``'s, one per frame. Outputs: ``sys``'s ``p`` outputs at each of
    the frame's ``n`` samples, sample by sample (``n p`` in all; output ``i p + r`` is
    output ``r`` at sample ``i``). ``n = 1`` returns ``sys``.
    """
    if n == 1:
        return sys
    a, b, c, d = _matrices(sys)
    powers, gammas = [np.eye(a.shape[0])], [np.zeros_like(b)]
    for _ in range(n):  # A^i and sum_{j<i} A^j B
        gammas.append(gammas[-1] + powers[-1] @ b)
        powers.append(a @ powers[-1])
    c_n = np.vstack([c @ powers[i] for i in range(n)])
    d_n = np.vstack([c @ gammas[i] + d for i in range(n)])
    labels = [f"{name}[{i}]" for i in range(n) for name in sys.output_labels]
    return control.ss(powers[n], gammas[n], c_n, d_n, n * sys.dt, inputs=sys.input_labels, outputs=labels,
                      name=sys.name)


def lift_controller(sys: control.StateSpace, n: int) -> control.StateSpace:
    """A controller ``sys`` (sampled at ``dt``) read at the first period of each ``n``-period frame.

    Inputs: its ``q`` inputs at each of the frame's ``n`` samples (as :func:`lift_plant`'s
    outputs). Output: its output at the frame's first sample, from the state at the
    frame's start and the first sample's inputs; the state then runs through the
    frame's ``n`` samples. ``n = 1`` returns ``sys``.
    """
    if n == 1:
        return sys
    a, b, c, d = _matrices(sys)
    q = b.shape[1]
    b_n = np.zeros((a.shape[0], n * q))
    power = np.eye(a.shape[0])
    for i in reversed(range(n)):  # sample i's input reaches the next frame through A^(n-1-i)
        b_n[:, i * q:(i + 1) * q] = power @ b
        power = a @ power
    d_n = np.zeros((c.shape[0], n * q))
    d_n[:, :q] = d
    labels = [f"{name}[{i}]" for i in range(n) for name in sys.input_labels]
    return control.ss(power, b_n, c, d_n, n * sys.dt, inputs=labels, outputs=sys.output_labels, name=sys.name)


def frame_periods(sys: control.StateSpace, outputs_per_sample: int) -> int:
    """The frame (in control periods) of a plant :func:`lift_plant` made, from its ``outputs_per_sample``.

    Raises
    ------
    ValueError
        If its output count is not a whole number of samples.
    """
    n, rest = divmod(sys.noutputs, outputs_per_sample)
    if rest or n < 1:
        raise ValueError(f"a plant of {sys.noutputs} outputs is no whole number of samples of {outputs_per_sample}")
    return n


def periodic_spectral_radius(plant: control.StateSpace, controller: control.StateSpace, n: int, *,
                             held=None, gain: float = 1.0) -> float:
    """Spectral radius of the periodic loop's monodromy over one frame: < 1 is stable (the exact check).

    The loop at the control period ``dt``: the controller reads ``plant``'s outputs every
    period and commands ``u = -gain K y`` (``controller`` is ``K``, outputs to inputs); the
    plant's inputs in ``held`` (indices; default all) take the command of the frame's first
    period and hold it for ``n`` periods, the others take every period's command.

    Parameters
    ----------
    plant, controller : control.StateSpace
        Sampled at the same ``dt``, not lifted; ``plant`` strictly proper (a
        :class:`~lavctl.linear.Realization`, complex, will do for it).
    n : int
        Control periods per frame.
    held : sequence of int, optional
    gain : float
    """
    ap, bp, cp, dp = (np.asarray(m) for m in (plant.A, plant.B, plant.C, plant.D))  # complex allowed
    ak, bk, ck, dk = _matrices(controller)
    if np.any(dp != 0):
        raise ValueError("the periodic loop needs a strictly proper plant")
    held = np.arange(bp.shape[1]) if held is None else np.asarray(held, dtype=int)
    mask = np.zeros(bp.shape[1])
    mask[held] = 1.0
    npl, nk, m = ap.shape[0], ak.shape[0], bp.shape[1]
    dim = npl + nk + m  # plant, controller, the held commands
    # The command each period: u = -gain (ck xk + dk cp xp).
    command = -gain * np.hstack([dk @ cp, ck, np.zeros((m, m))])
    monodromy = np.eye(dim, dtype=np.result_type(ap, bp, cp))
    for i in range(n):
        fresh = command if i == 0 else np.hstack([np.zeros((m, npl + nk)), np.eye(m)])
        # What the plant takes: held inputs the frame's command, the others this period's.
        taken = np.diag(mask) @ fresh + np.diag(1 - mask) @ command
        step = np.zeros((dim, dim), dtype=monodromy.dtype)
        step[:npl, :npl] = ap
        step[:npl] += bp @ taken
        step[npl:npl + nk, :npl] = bk @ cp
        step[npl:npl + nk, npl:npl + nk] = ak
        step[npl + nk:] = fresh
        monodromy = step @ monodromy
    return float(np.max(np.abs(np.linalg.eigvals(monodromy))))
