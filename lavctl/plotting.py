"""Plots a control engineer reads. Each function takes an optional Axes and returns the figure.

Nothing here shows or saves a figure on its own; :func:`save_figure` writes one
atomically for the scripts and the CLI that ask for it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .dynamics.rotor import RotorModel
from .fileio import atomic_path
from .leg_response import LegResponse

__all__ = ["RPM_PER_RAD_S", "plot_rotor_curves", "plot_leg_step", "save_figure", "plot_reachable_sets",
    "plot_loop_bode", "plot_pole_zero", "plot_steps", "plot_flight", "GAIN_SET_COLORS", "gain_set_color",
    "plot_control_chain", "bode_plot", "nyquist_plot", "step_plot", "plot_servo_voltage",
    "plot_vehicle_sketch", "THIN_BUCKETS", "thin_lines"]

RPM_PER_RAD_S = 60.0 / (2.0 * np.pi)


def plot_rotor_curves(rotor: RotorModel, *, hover_rpm=None, rpm_max: float = 8000.0, axes=None):
    """Thrust and counter-torque against rotor speed (the paper's Figs. 8-9).

    Parameters
    ----------
    rotor : RotorModel
        From :attr:`lavctl.Vehicle.rotor_model`.
    hover_rpm : float, optional
        Marks the hover trim speed on both plots.
    rpm_max : float
        Upper end of the speed axis, rpm.
    axes : sequence of two matplotlib Axes, optional
        Where to draw thrust and counter-torque; a new figure if omitted.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt

    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(9.0, 3.6), layout="constrained")
    rpm = np.linspace(0.0, rpm_max, 201)
    thrust, torque = (np.asarray(v).ravel() for v in rotor.forces(rpm / RPM_PER_RAD_S))
    panels = (
        (axes[0], thrust, "thrust [N]", "Fig. 8: thrust, Eq. (8)"),
        (axes[1], torque, "counter-torque [N m]", "Fig. 9: counter-torque, Eq. (9)"),
    )
    for ax, values, ylabel, title in panels:
        ax.plot(rpm, values, lw=1.5, label="model")
        if hover_rpm is not None:
            at = np.interp(hover_rpm, rpm, values)
            ax.plot([hover_rpm], [at], "o", color="C3", label=f"hover, {hover_rpm:.0f} rpm")
        ax.set_xlabel("rotor speed [rpm]")
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left")
    return axes[0].figure


def plot_leg_step(response: LegResponse, *, band=None, ax=None):
    """A leg's step response with the band where a PD servo can come to rest.

    Parameters
    ----------
    response : LegResponse
    band : (float, float), optional
        ``(e_low, e_high)`` from :func:`lavctl.leg_response.rest_offset_band`, rad;
        drawn as the angles ``theta_ref - e`` the leg can stop at.
    ax : matplotlib.axes.Axes, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = response.plot(ax=ax)
    ax = fig.axes[0] if ax is None else ax
    if band is not None:
        final_ref = np.degrees(response.theta_ref[-1])
        lo, hi = np.degrees(band)
        ax.axhspan(final_ref - hi, final_ref - lo, color="C2", alpha=0.15, label="rest band (no I action)")
        ax.legend(loc="best")
    return fig


#: Buckets of :func:`thin_lines`: 2,000 across an axis's x range, over twice the pixel columns of a 7 inch
#: wide figure at the report's 110 dpi.
THIN_BUCKETS = 2000


def thin_lines(fig, buckets: int = THIN_BUCKETS) -> int:
    """Thin every long time series of ``fig`` to the points that draw the same: in each of ``buckets``
    equal runs of samples, the smallest and the largest value (in their order), with the first and last
    point kept. A 30 s flight's 30,000 samples become at most 4,002 points, whose drawing at the report's
    resolution is the same envelope, so drawing, SVG and the legend's placement cost a seventh.

    Lines with markers, with x not increasing, with non-finite values or already short are left alone.

    Returns
    -------
    int
        How many lines were thinned.
    """
    thinned = 0
    for ax in fig.axes:
        for line in ax.get_lines():
            x, y = np.asarray(line.get_xdata(), dtype=float), np.asarray(line.get_ydata(), dtype=float)
            n = x.size
            if (n <= 2 * buckets + 2 or y.shape != x.shape or line.get_marker() not in ("None", None, "", " ")
                    or not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))) or np.any(np.diff(x) < 0)):
                continue
            k = n // buckets
            body = y[: buckets * k].reshape(buckets, k)
            base = np.arange(buckets) * k
            lo, hi = base + np.argmin(body, axis=1), base + np.argmax(body, axis=1)
            keep = np.unique(np.concatenate([[0], lo, hi, np.arange(buckets * k, n)[-1:], [n - 1]]))
            line.set_data(x[keep], y[keep])
            thinned += 1
    return thinned


def save_figure(fig, path, **kwargs) -> Path:
    """Save ``fig`` to ``path`` by way of a temporary file, so no half-written image is left."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=path.suffix.lstrip(".") or None, **kwargs)
    return path


def plot_reachable_sets(sets, *, paths=None, ax=None):
    """Reachable CoG sets (boundaries, mm) on one set of axes; returns the figure.

    Parameters
    ----------
    sets : sequence of lavctl.controllers.allocation.reachable.ReachableSet
    paths : dict of str to ndarray (n, 2), optional
        CoG trajectories (m) to draw over the sets, by label.
    ax : matplotlib Axes, optional
    """
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(7.0, 3.6), layout="constrained")
    for k, reach in enumerate(sets):
        b = np.vstack([reach.boundary_m, reach.boundary_m[:1]]) * 1e3
        ax.fill(b[:, 0], b[:, 1], color=f"C{k}", alpha=0.15)
        ax.plot(b[:, 0], b[:, 1], color=f"C{k}", lw=1.4, label=f"{reach.label}: {reach.area_m2 * 1e6:.0f} mm$^2$")
    for k, (label, path) in enumerate((paths or {}).items()):
        ax.plot(path[:, 0] * 1e3, path[:, 1] * 1e3, color=f"C{k + len(sets)}", lw=0.9, ls="--", label=label)
    ax.set_xlabel("$G_X$ [mm] (forward)")
    ax.set_ylabel("$G_Y$ [mm] (left)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    return ax.figure


def plot_loop_bode(analysis_sets, frequencies, loops, closed, *, measured=None, axes=None):
    """Bode plot of one axis: loop gain with its margins marked, and the closed loop with measured points.

    Parameters
    ----------
    analysis_sets : dict of str to LoopAnalysis
        By label (e.g. "Table 3", "tuned"). A stable loop's gain margin is drawn
        as an arrow from its loop gain up to 0 dB at the phase crossing, and its
        phase margin as an arrow from -180 deg at the gain crossover; an
        unstable loop is labelled so, with no margins, and its closed loop is
        not drawn (it has no frequency response).
    frequencies : ndarray
        rad/s.
    loops, closed : dict of str to ndarray (complex)
        Loop ``L(jw)`` and closed-loop ``T(jw)`` responses by the same labels.
    measured : (ndarray, ndarray), optional
        Frequencies and complex closed-loop responses measured in the nonlinear simulation.
    axes : sequence of 2 Axes, optional
    """
    import matplotlib.pyplot as plt

    if axes is None:
        _, axes = plt.subplots(2, 1, figsize=(7.2, 6.0), sharex=True, layout="constrained")
    mag_ax, ph_ax = axes
    for label, a in analysis_sets.items():
        color = gain_set_color(label)
        m = a.margins
        if a.stable and m is not None:
            gm = "GM unbounded" if m.gain_margin is None else f"GM {m.gain_margin_db:.1f} dB"
            pm = "no crossover" if m.phase_margin_deg is None else f"PM {m.phase_margin_deg:.1f} deg"
            text = f"L, {label}: {gm}, {pm}"
        else:
            text = f"L, {label}: closed loop UNSTABLE (no margins)"
        mag = 20 * np.log10(np.abs(loops[label]))
        phase = np.degrees(np.unwrap(np.angle(loops[label])))
        # Wrap the unwrapped phase so that it starts within (-360, 0]: -180 deg crossings read as such.
        phase -= 360.0 * np.ceil(phase[0] / 360.0)
        mag_ax.semilogx(frequencies, mag, color=color, label=text)
        ph_ax.semilogx(frequencies, phase, color=color)
        if a.stable:
            mag_ax.semilogx(frequencies, 20 * np.log10(np.abs(closed[label])), color=color, ls="--", lw=0.9,
                            label=f"T (reference to angle), {label}")
            ph_ax.semilogx(frequencies, np.degrees(np.unwrap(np.angle(closed[label]))), color=color, ls="--", lw=0.9)
        if a.stable and m is not None:
            if m.gain_margin is not None and np.isfinite(m.gain_margin_rad_s):
                w = m.gain_margin_rad_s
                mag_ax.annotate("", xy=(w, 0.0), xytext=(w, -m.gain_margin_db),
                                arrowprops=dict(arrowstyle="->", color=color, lw=1.2))
                mag_ax.plot([w], [-m.gain_margin_db], "v", color=color, ms=5)
            if m.phase_margin_deg is not None:
                w = m.crossover_rad_s
                at = float(np.interp(np.log(w), np.log(frequencies), phase))
                floor = -180.0 + 360.0 * round((at + 180.0 - m.phase_margin_deg) / 360.0)
                ph_ax.annotate("", xy=(w, floor + m.phase_margin_deg), xytext=(w, floor),
                               arrowprops=dict(arrowstyle="->", color=color, lw=1.2))
                mag_ax.axvline(w, color=color, lw=0.6, ls=":")
    if measured is not None:
        w, resp = measured
        mag_ax.semilogx(w, 20 * np.log10(np.abs(resp)), "ko", ms=4, label="T measured in the nonlinear flight")
        ph_ax.semilogx(w, np.degrees(np.angle(resp)), "ko", ms=4)
    ph_ax.axhline(-180, color="0.6", lw=0.6)
    mag_ax.axhline(0, color="0.5", lw=0.6)
    mag_ax.set_ylabel("magnitude [dB]")
    ph_ax.set_ylabel("phase [deg]")
    ph_ax.set_xlabel("frequency [rad/s] (Nyquist frequency at the right edge)")
    mag_ax.set_ylim(-80, 80)
    handles, labels = mag_ax.get_legend_handles_labels()
    mag_ax.figure.legend(handles, labels, loc="outside lower center", fontsize=7, ncol=2)
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    return mag_ax.figure


def plot_pole_zero(zeros_rad_s, poles_by_label, *, title=None, radius_rad_s: float = 60.0, ax=None):
    """Pole-zero map in the s-plane (rad/s): the plant's zeros and each gain set's closed-loop poles.

    Parameters
    ----------
    zeros_rad_s : array_like of complex
        The torque-to-angle plant's transmission zeros (continuous), rad/s.
    poles_by_label : dict of str to PoleSummary
        Closed-loop poles (the other axes' integrators left out); unstable
        poles are ringed in red.
    radius_rad_s : float
        The map draws ``|s| <= radius_rad_s`` (where the attitude loop's poles and
        the reaction zeros are); poles and zeros beyond it are counted in the legend.
        The view is fitted to what is drawn (15 % beyond its extremes, the origin
        included), so a cluster a few rad/s across fills the map.
    """
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(7.0, 4.0), layout="constrained")
    z = np.asarray(zeros_rad_s, dtype=complex)
    near = np.abs(z) <= radius_rad_s
    drawn = [z[near]]
    far = int(np.count_nonzero(~near))
    ax.plot(z[near].real, z[near].imag, "o", mfc="none", mec="k", ms=8,
            label="plant zeros (torque to angle)" + (f"; {far} beyond {radius_rad_s:g} rad/s" if far else ""))
    unstable_notes = 0
    for label, summary in poles_by_label.items():
        color = gain_set_color(label)
        pts = []
        for p in list(summary.poles) + list(summary.unstable):
            pts += [p.s, p.s.conjugate()] if p.pair else [p.s]
        pts = np.array(pts, dtype=complex)
        near = np.abs(pts) <= radius_rad_s
        far = int(np.count_nonzero(~near))
        drawn.append(pts[near])
        ax.plot(pts[near].real, pts[near].imag, "x", color=color, ms=7,
                label=f"closed-loop poles, {label}" + (f"; {far} beyond {radius_rad_s:g} rad/s" if far else ""))
        for p in summary.unstable:
            if abs(p.s) <= radius_rad_s:
                ax.plot([p.s.real], [p.s.imag], "o", mfc="none", mec="r", ms=13)
        if summary.unstable:
            # Above the map, under the title: inside it the note covered the poles it fitted to.
            ax.text(0.0, 1.01 + 0.05 * unstable_notes, f"{label}: UNSTABLE, " + "; ".join(
                p.describe() for p in summary.unstable), transform=ax.transAxes, fontsize=7, color="r", va="bottom")
            unstable_notes += 1
    ax.axvline(0, color="0.5", lw=0.6)
    ax.axhline(0, color="0.5", lw=0.6)
    x0, x1, y = pole_zero_view(np.concatenate(drawn + [np.zeros(1, complex)]))
    ax.set_xlim(x0, x1)
    ax.set_ylim(-y, y)
    ax.set_xlabel("Re s [1/s]")
    ax.set_ylabel("Im s [rad/s]")
    if title:
        ax.set_title(title, fontsize=10, pad=6 + 10 * unstable_notes)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    return ax.figure


def pole_zero_view(points, margin: float = 0.15, least_rad_s: float = 0.5):
    """Limits of a pole-zero map around ``points`` (complex, rad/s): ``(re_min, re_max, im_half)``.

    The extremes of the points widened by ``margin`` of the span (at least
    ``least_rad_s``), symmetric in the imaginary part (conjugates), with room right
    of the imaginary axis for a pole that crosses it.
    """
    p = np.asarray(points, dtype=complex)
    span = max(float(np.ptp(p.real)) if p.size else 0.0, float(np.max(np.abs(p.imag))) if p.size else 0.0,
               least_rad_s)
    pad = margin * span
    re_min = float(np.min(p.real)) - pad if p.size else -span
    re_max = max(float(np.max(p.real)) + pad if p.size else 0.0, pad)
    im_half = max(float(np.max(np.abs(p.imag))) if p.size else 0.0, 0.5 * span) + pad
    return re_min, re_max, im_half


def plot_steps(t, curves, *, reference_deg, ylabel, ax=None):
    """Step responses (deg) against time (s): ``curves`` maps labels to arrays."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(7.0, 3.2), layout="constrained")
    for k, (label, y) in enumerate(curves.items()):
        style = {"color": gain_set_color(label)} if any(label.startswith(g) for g in GAIN_SET_COLORS) else {}
        ax.plot(t, y, lw=1.2, label=label, ls="-" if k % 2 == 0 else "--", **style)
    ax.axhline(reference_deg, color="0.4", ls="--", lw=0.8, label=f"reference, {reference_deg:g} deg")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return ax.figure


def plot_servo_voltage(t, voltages, supply_V: float, *, servo: str, ax=None):
    """One servo's command voltage (V) against time (s) per gain set, with its supply clip; returns the figure.

    Parameters
    ----------
    t : ndarray
        s.
    voltages : dict of str to ndarray
        The servo's voltage per gain set label.
    supply_V : float
        The supply the PD output is clipped at (+-), V: a trace along it is a saturated servo.
    servo : str
        Its name (``FL_roll``), for the label.
    ax : Axes, optional
    """
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(7.0, 2.6), layout="constrained")
    for label, v in voltages.items():
        ax.plot(t, v, lw=0.9, color=gain_set_color(label), label=f"{servo} voltage, {label}")
    for sign in (1, -1):
        ax.axhline(sign * supply_V, color="C3", ls=":", lw=0.9, label="supply clip" if sign > 0 else None)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("voltage [V]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    return ax.figure


def plot_vehicle_sketch(params, *, ax=None):
    """The vehicle seen from above, to scale: body frame axes, hips, legs at the nominal pose, rotors and
    their spin, and the sign of each attitude angle; returns the figure.

    Parameters
    ----------
    params : lavctl.VehicleParams
    ax : Axes, optional
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, FancyArrowPatch

    if ax is None:
        _, ax = plt.subplots(figsize=(7.0, 5.0), layout="constrained")
    leg, rotor = params.leg, params.rotor
    reach = leg.roll_axis_offset + leg.tip_distance
    for sx, sy, name in ((1, 1, "FL"), (1, -1, "FR"), (-1, 1, "RL"), (-1, -1, "RR")):
        hx, hy = sx * leg.hip_x, sy * leg.hip_y
        ax.plot([0, hx], [0, hy], color="0.6", lw=1.0)
        ax.plot([hx, hx], [hy, hy + sy * reach], color="C0", lw=2.5)  # theta_yaw = 0: straight outwards
        ax.plot([hx], [hy], "ko", ms=4)
        ax.text(hx, hy + sy * (reach + 0.03), name, ha="center", va="center", fontsize=8)
    for r, label in ((rotor.front, "front rotor"), (rotor.rear, "rear rotor")):
        ax.add_patch(Circle((r.x, 0.0), rotor.radius, fill=False, color="C1", lw=1.2))
        turn = "counter-clockwise" if r.spin > 0 else "clockwise"
        ax.text(r.x, -0.6 * rotor.radius, f"{label}\n{turn}", ha="center", va="center", fontsize=7, color="C1")
    for dx, dy, text in ((0.12, 0.0, "x (forward)"), (0.0, 0.12, "y (left)")):
        ax.add_patch(FancyArrowPatch((0, 0), (dx, dy), arrowstyle="-|>", mutation_scale=12, color="k"))
        ax.text(dx * 1.15, dy * 1.15 + (0.01 if dy else -0.02), text, fontsize=8)
    ax.plot([0], [0], "k+", ms=8)
    ax.text(0.01, 0.02, "CoG\n(z up)", fontsize=7, ha="left", va="bottom")
    span_x = max(leg.hip_x, abs(rotor.front.x) + rotor.radius, abs(rotor.rear.x) + rotor.radius) + 0.05
    span_y = leg.hip_y + reach + 0.06
    ax.set_xlim(-span_x, span_x)
    ax.set_ylim(-span_y, span_y)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("seen from above, legs at the nominal pose (yaw and roll joints at 0)\n"
                 "+pitch: nose DOWN (right-handed about +y); +roll: left side UP (about +x); "
                 "+yaw: nose LEFT (about +z)", fontsize=8)
    ax.grid(True, alpha=0.2)
    return ax.figure


def plot_flight(result, title=None, ax=None):
    """Pitch, roll and yaw (deg) of a flight against their references; returns the figure.

    Parameters
    ----------
    result : lavctl.FlightResult
        A flight (:meth:`lavctl.ClosedLoop.fly`, :func:`lavctl.simulate`).
    title : str, optional
        Default: the references, ``"step to pitch 5, roll 0, yaw 0 deg"``.
    ax : Axes, optional
    """
    import math

    import matplotlib.pyplot as plt

    from .conventions import AXES

    if ax is None:
        _, ax = plt.subplots(figsize=(7.0, 3.8), layout="constrained")
    for k, (axis, color) in enumerate(zip(AXES, ("C0", "C1", "C2"))):
        ax.plot(result.t, np.degrees(result.attitude[:, k]), color=color, lw=1.3, label=axis)
        ax.axhline(math.degrees(result.reference[k]), color=color, ls="--", lw=0.8, label=f"{axis} reference")
    if title is None:
        title = "step to " + ", ".join(f"{a} {math.degrees(r):g}" for a, r in zip(AXES, result.reference)) + " deg"
    ax.set_xlabel("time [s]")
    ax.set_ylabel("angle [deg]")
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    return ax.figure


#: One colour per gain set, the same in every figure of the report.
GAIN_SET_COLORS = {"Table 3": "C0", "tuned": "C1", "file": "C2"}


def gain_set_color(label: str) -> str:
    """The colour of a gain set's curves: Table 3 blue, tuned orange, anything else green."""
    for key, color in GAIN_SET_COLORS.items():
        if label.startswith(key):
            return color
    return GAIN_SET_COLORS["file"]


def plot_control_chain(ax=None):
    """Block diagram of the attitude control chain (Section 4), with the equations that implement it.

    PD (Eq. 18) -> torque -> reference CoG (Eq. 19) -> allocation (NLP or Eqs. 15-17)
    -> leg servos (Eq. 6) -> CoG (Eqs. 13-14) -> vehicle; the yaw torque goes to
    the rotor speed split, whose centre-of-thrust shift Eq. 19 subtracts.
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyBboxPatch

    if ax is None:
        _, ax = plt.subplots(figsize=(9.0, 3.0), layout="constrained")
    ax.set_xlim(0, 100)
    ax.set_ylim(0, 34)
    ax.axis("off")
    boxes = {
        "ref": (1, 18, 9, "reference\npitch, roll, yaw"),
        "pd": (14, 18, 13, "attitude PD\nEq. 18 (kp, kd, tf)"),
        "cog": (31, 18, 14, "reference CoG\nEq. 19"),
        "alloc": (49, 18, 14, "allocation\nNLP / Eqs. 15-17"),
        "servo": (67, 18, 13, "8 leg servos\nEq. 6, friction"),
        "body": (85, 10, 14, "vehicle\nmultibody"),
        "rotor": (49, 2, 14, "rotor speeds\nyaw split, Eqs. 7-9"),
    }
    centre = {}
    for key, (x, y, w, text) in boxes.items():
        ax.add_patch(FancyBboxPatch((x, y), w, 9, boxstyle="round,pad=0.4", fc="#eef3fa", ec="#335", lw=1.0))
        ax.text(x + w / 2, y + 4.5, text, ha="center", va="center", fontsize=8)
        centre[key] = (x, y, w)

    def arrow(x0, y0, x1, y1, label=None, dy=1.2):
        ax.annotate("", xy=(x1, y1), xytext=(x0, y0), arrowprops=dict(arrowstyle="->", color="#335", lw=1.0))
        if label:
            ax.text((x0 + x1) / 2, (y0 + y1) / 2 + dy, label, ha="center", va="bottom", fontsize=7, color="#335")

    arrow(10.4, 22.5, 13.6, 22.5)
    arrow(27.4, 22.5, 30.6, 22.5, "torque")
    arrow(45.4, 22.5, 48.6, 22.5, "$G_{ref}$")
    arrow(63.4, 22.5, 66.6, 22.5, r"$\theta_{ref}$")
    arrow(80.4, 22.5, 86, 19.6)
    ax.text(80.8, 25.0, "leg\nangles", ha="left", va="bottom", fontsize=7, color="#335")
    arrow(20.5, 17.6, 48.6, 6.5, "yaw torque", dy=-3.5)
    arrow(63.4, 6.5, 84.6, 12.5, "thrust, counter-torque", dy=-3.5)
    arrow(56, 11.0, 40, 17.6, "centre of thrust", dy=-3.2)
    # The measured attitude feeds back to the PD.
    ax.annotate("", xy=(20.5, 27.8), xytext=(92, 19.6),
                arrowprops=dict(arrowstyle="->", color="#933", lw=1.0, connectionstyle="angle,angleA=90,angleB=0"))
    ax.text(60, 31.2, "measured attitude and rates (1 kHz, zero-order hold)", ha="center", fontsize=7, color="#933")
    return ax.figure


# --------------------------------------------------------------------------- any SISO loop


def _response(L, w, dt) -> np.ndarray:
    return np.ravel(L(np.exp(1j * w * dt) if dt else 1j * w))


def _loop_and_margins(L, margins, title):
    """An AxisLoop's ``L``, margins and title, or ``L`` as given."""
    if hasattr(L, "L") and hasattr(L, "margins"):
        return L.L, (L.margins if margins is None else margins), (title or L.title())
    from .linear.margins import loop_margins

    return L, (loop_margins(L) if margins is None else margins), title


def bode_plot(L, *, margins=None, title=None, axes=None):
    """Bode plot of a SISO loop with every crossing and its margins marked; returns the figure.

    Parameters
    ----------
    L : lavctl.linear.AxisLoop or control.LTI
        An axis's loop (:func:`lavctl.axis_loop`: its ``L`` and margins) or any SISO loop transfer.
    margins : lavctl.linear.LoopMargins, optional
        Its margins; :func:`lavctl.loop_margins` of ``L`` if None. Every gain crossover is a
        dotted line; the gain margin an arrow up to 0 dB at its phase crossing (the Nyquist
        frequency of a sampled loop at the right edge), the phase margin an arrow from
        -180 deg. A loop that is not stable is labelled so, with no margins.
    title : str, optional
    axes : sequence of 2 Axes, optional
        Magnitude and phase.
    """
    import matplotlib.pyplot as plt

    from .linear.loops import loop_frequency_grid

    L, m, title = _loop_and_margins(L, margins, title)
    if axes is None:
        _, axes = plt.subplots(2, 1, figsize=(7.2, 5.6), sharex=True, layout="constrained")
    mag_ax, ph_ax = axes
    w = loop_frequency_grid(m, 3000)
    resp = _response(L, w, m.dt)
    mag = 20 * np.log10(np.abs(resp))
    phase = np.degrees(np.unwrap(np.angle(resp)))
    phase -= 360.0 * np.ceil(phase[0] / 360.0)  # starts within (-360, 0]: -180 deg crossings read as such
    mag_ax.semilogx(w, mag, color="C0", label="L")
    ph_ax.semilogx(w, phase, color="C0")
    for c in m.gain_crossovers:
        for ax in axes:
            ax.axvline(c.frequency_rad_s, color="0.5", lw=0.6, ls=":")
    if m.stable:
        if m.gain_margin is not None:
            wg = min(m.gain_margin_rad_s, w[-1])
            mag_ax.annotate("", xy=(wg, 0.0), xytext=(wg, -m.gain_margin_db),
                            arrowprops=dict(arrowstyle="->", color="C3", lw=1.2))
            mag_ax.plot([wg], [-m.gain_margin_db], "v", color="C3", ms=6,
                        label=f"GM {m.gain_margin_db:.1f} dB at {m.gain_margin_rad_s:.4g} rad/s"
                              + (" (Nyquist)" if m.gain_margin_where == "nyquist" else ""))
        if m.phase_margin_deg is not None:
            wc = m.crossover_rad_s
            at = float(np.interp(np.log(wc), np.log(w), phase))
            floor = -180.0 + 360.0 * round((at + 180.0 - m.phase_margin_deg) / 360.0)
            ph_ax.annotate("", xy=(wc, floor + m.phase_margin_deg), xytext=(wc, floor),
                           arrowprops=dict(arrowstyle="->", color="C2", lw=1.2))
            ph_ax.plot([wc], [floor + m.phase_margin_deg], "o", color="C2", ms=5,
                       label=f"PM {m.phase_margin_deg:.1f} deg at {wc:.4g} rad/s")
    else:
        mag_ax.text(0.02, 0.04, "closed loop NOT STABLE: no margins", transform=mag_ax.transAxes, color="C3")
    mag_ax.axhline(0, color="0.5", lw=0.6)
    ph_ax.axhline(-180, color="0.6", lw=0.6)
    mag_ax.set_ylabel("|L| [dB]")
    ph_ax.set_ylabel("phase of L [deg]")
    ph_ax.set_xlabel("frequency [rad/s]" + (" (Nyquist frequency at the right edge)" if m.dt else ""))
    mag_ax.legend(fontsize=8, loc="lower left")
    if m.stable and m.phase_margin_deg is not None:
        ph_ax.legend(fontsize=8, loc="lower left")
    if title:
        mag_ax.set_title(title, fontsize=10)
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    return mag_ax.figure


def nyquist_plot(L, *, margins=None, title=None, radius: float = 3.0, ax=None):
    """Nyquist plot of a SISO loop, ``L`` and its mirror, with -1, the unit circle and the crossings;
    returns the figure.

    Parameters
    ----------
    L : lavctl.linear.AxisLoop or control.LTI
        As :func:`bode_plot`.
    margins : lavctl.linear.LoopMargins, optional
        As :func:`bode_plot`: the gain crossovers are marked on the curve, the phase crossings
        above unit gain on the real axis.
    title : str, optional
        Default the margins' summary.
    radius : float
        The view, clipped to this distance from the origin (a loop with integrators leaves it at
        low frequency); what decides stability is the curve near -1.
    ax : Axes, optional
    """
    import matplotlib.pyplot as plt

    from .linear.loops import loop_frequency_grid

    L, m, title = _loop_and_margins(L, margins, title)
    if ax is None:
        _, ax = plt.subplots(figsize=(5.6, 5.6), layout="constrained")
    w = loop_frequency_grid(m, 3000)
    resp = _response(L, w, m.dt)
    inside = np.abs(resp) < 10 * radius
    ax.plot(resp.real[inside], resp.imag[inside], color="C0", label="L(jw), w > 0")
    ax.plot(resp.real[inside], -resp.imag[inside], color="C0", ls="--", lw=0.8, label="its mirror, w < 0")
    t = np.linspace(0, 2 * np.pi, 361)
    ax.plot(np.cos(t), np.sin(t), color="0.6", lw=0.6)
    ax.plot([-1], [0], "r+", ms=12, mew=2, label="-1")
    if m.stable:
        for c in m.phase_crossings:
            if c.factor > 1.0 and np.isfinite(c.factor):
                ax.plot([-1 / c.factor], [0], "v", color="C3", ms=6)
        for c in m.gain_crossovers:
            v = _response(L, np.array([c.frequency_rad_s]), m.dt)[0]
            ax.plot([v.real], [v.imag], "o", color="C2", ms=5)
    ax.set_xlim(-radius, radius)
    ax.set_ylim(-radius, radius)
    ax.set_aspect("equal")
    ax.set_xlabel("Re L")
    ax.set_ylabel("Im L")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(title or m.summary(), fontsize=9)
    return ax.figure


def step_plot(T, duration_s: float = 5.0, *, reference_deg: float = 1.0, title=None, ax=None):
    """A step of ``reference_deg`` through a closed loop, angle (deg) against time (s); returns the figure.

    Parameters
    ----------
    T : lavctl.linear.AxisLoop or control.LTI
        An axis's loop (its ``T``, reference to angle) or any SISO closed loop; a sampled one
        is stepped at its own period.
    duration_s : float
        s.
    reference_deg : float
        The step, deg (the loop is linear: the response scales with it).
    title : str, optional
    ax : Axes, optional
    """
    import control
    import matplotlib.pyplot as plt

    if hasattr(T, "T") and hasattr(T, "title"):
        T, title = T.T, (title or T.title().replace(" loop,", " step,"))

    if not (np.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s must be a positive number of seconds, got {duration_s!r}")
    if ax is None:
        _, ax = plt.subplots(figsize=(7.0, 3.2), layout="constrained")
    dt = float(T.dt or 0.0)
    t = np.arange(0.0, duration_s + dt / 2, dt) if dt else np.linspace(0.0, duration_s, 2001)
    out = control.step_response(T, t)
    y = np.ravel(out.outputs) * reference_deg
    if dt:
        ax.step(out.time, y, where="post", lw=1.2, label="angle")
    else:
        ax.plot(out.time, y, lw=1.2, label="angle")
    ax.axhline(reference_deg, color="0.4", ls="--", lw=0.8, label=f"reference, {reference_deg:g} deg")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("angle [deg]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    return ax.figure
