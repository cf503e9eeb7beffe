"""The report: one self-contained HTML page, its figures as PNG and SVG, its data as CSV and JSON.

:func:`build_report` writes into a fresh temporary folder beside the target and
moves it into place only when everything is written, so an interrupted or
failed run never leaves a half report over a good one.

Contents: the parameter table with sources; rotor curves (Figs. 8-9); servo
steps (Figs. 6-7); per axis the loop and closed-loop Bode plots with margins
and the frequency response measured in the nonlinear simulation, the linear
against the nonlinear 1 deg step, and the poles; Table 3 against tuned gains,
linear figures and nonlinear flights side by side; the eight Table 4 patterns
(Figs. 12-19) with metrics; the reachable CoG sets of the NLP and the rules.
"""

from __future__ import annotations

import base64
import csv
import io
import json
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .conventions import AXES
from .errors import LavctlError
from .fileio import json_ready

DEFAULT_OUT = Path("reports")


@dataclass(frozen=True)
class ReportResult:
    path: Path
    summary: dict
    elapsed_s: float


def check_output_dir(out_dir) -> Path:
    """Refuse an output folder that is a file, or whose parent is missing or not writable."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise LavctlError(f"{out}: exists and is not a directory")
    parent = out.absolute().parent
    if not parent.is_dir():
        raise LavctlError(f"{out}: parent folder {parent} does not exist")
    if not os.access(parent, os.W_OK) or (out.is_dir() and not os.access(out, os.W_OK)):
        raise LavctlError(f"{out}: cannot be written")
    return out


def _fmt(v, digits=3):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return f"{v:.{digits}f}"


class _Writer:
    """Collects figures (PNG and SVG files, base64 for the page) and CSV files in a folder."""

    def __init__(self, folder: Path):
        self.folder = folder
        (folder / "figures").mkdir(parents=True)
        (folder / "data").mkdir()

    def figure(self, fig, name: str) -> dict:
        import matplotlib.pyplot as plt

        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        (self.folder / "figures" / f"{name}.png").write_bytes(buf.getvalue())
        fig.savefig(self.folder / "figures" / f"{name}.svg", format="svg")
        plt.close(fig)
        return {"name": name, "data": base64.b64encode(buf.getvalue()).decode("ascii")}

    def csv(self, name: str, header, rows) -> None:
        with open(self.folder / "data" / f"{name}.csv", "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            w.writerows(rows)


def build_report(vehicle, out_dir=DEFAULT_OUT, *, gains=None, gains_source: str | None = None,
                 progress=None, flight_s: float = 30.0) -> ReportResult:
    """Build the whole report for ``vehicle`` into ``out_dir`` (replaced only once complete).

    Parameters
    ----------
    gains : lavctl.params.Gains, optional
        The gains to analyse and to start tuning from; default the model file's (Table 3).
    progress : callable, optional
        Called with the fraction done.
    flight_s : float
        Length of each Table 4 flight, s.
    """
    import matplotlib

    matplotlib.use("Agg")
    out = check_output_dir(out_dir)
    start = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}-", dir=out.absolute().parent))
    tmp.chmod(0o755)  # mkdtemp makes it private; a report is meant to be read
    try:
        summary, context = _write_all(vehicle, _Writer(tmp), gains, gains_source, progress, flight_s)
        elapsed = time.perf_counter() - start
        context["elapsed_s"] = elapsed
        summary["elapsed_s"] = elapsed
        (tmp / "summary.json").write_text(json.dumps(json_ready(summary), indent=2, allow_nan=False), encoding="utf-8")
        (tmp / "index.html").write_text(_render(context), encoding="utf-8")
        _swap_into_place(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if progress is not None:
        progress(1.0)
    return ReportResult(out, summary, elapsed)


def _swap_into_place(tmp: Path, out: Path) -> None:
    """Replace ``out`` by ``tmp``: the old report is moved aside first and removed last.

    Whatever else the folder holds (``reports/README.md``, a user's notes) is
    copied into the new one first: only the report's own files are replaced.
    """
    old = None
    if out.exists():
        _copy_missing(out, tmp)
        old = out.with_name(f".{out.name}-old-{os.getpid()}")
        os.replace(out, old)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _copy_missing(src: Path, dst: Path) -> None:
    """Copy into ``dst`` every file of ``src`` that ``dst`` lacks (folders merged, e.g. the analysis scripts' figures)."""
    for entry in src.iterdir():
        target = dst / entry.name
        if entry.is_dir() and not entry.is_symlink():
            if target.is_dir():
                _copy_missing(entry, target)
            elif not target.exists():
                shutil.copytree(entry, target, symlinks=True)
        elif not target.exists():
            shutil.copy2(entry, target, follow_symlinks=False)


def _render(context: dict) -> str:
    from jinja2 import Environment, PackageLoader, select_autoescape

    env = Environment(loader=PackageLoader("lavctl", "templates"), autoescape=select_autoescape(["html"]))
    return env.get_template("report.html").render(**context)


def _metric_row(m):
    return {"rise": _fmt(m.rise_time_s, 2), "os": _fmt(m.overshoot_pct, 1), "settle": _fmt(m.settling_time_s, 2),
            "tail": _fmt(m.max_tail_error_deg, 3), "other": _fmt(m.max_other_axes_deg, 2)}


def _write_all(vehicle, w: _Writer, gains, gains_source, progress, flight_s):
    from . import __version__
    from .controllers.allocation_nlp import NlpAllocation
    from .controllers.reachable import nlp_reachable_set, rule_reachable_set, torque_authority
    from .leg_response import rest_offset_band, simulate_leg
    from .linear import LINEAR_POSE_ROLL_DEG
    from .loopshaping import FREQUENCIES_RAD_S, closed_loop, loop
    from .plotting import plot_flight, plot_leg_step, plot_loop_bode, plot_reachable_sets, plot_rotor_curves, plot_steps
    from .simulate import TABLE4, ClosedLoop
    from .tuning import Designer, axis_frequencies, gains_to_toml, measured_response, nonlinear_comparison, with_axis

    import control

    def tick(f):
        if progress is not None:
            progress(f)

    params = vehicle.params
    base = gains or params.gains
    source = gains_source or "Table 3 (model file)"
    summary = {"model": str(params.path), "vehicle": params.name, "gains_source": source, "lavctl": __version__}

    # 1. Parameters.
    records = list(params.records)
    w.csv("parameters", ["name", "value", "unit", "source"], [(r.name, r.value, r.unit, r.source) for r in records])
    summary["parameters"] = [r.to_dict() for r in records]

    # 2. Components.
    component_figures = [w.figure(plot_rotor_curves(vehicle.rotor_model, hover_rpm=float(vehicle.hover_trim().speed_rpm[0])),
                                  "rotor_curves")]
    for axis in ("yaw", "roll"):
        servo = vehicle.leg_servo(axis)
        target = math.radians(10.0)
        response = simulate_leg(servo, theta_ref=np.full(1000, target))
        fig = plot_leg_step(response, band=rest_offset_band(servo, target))
        fig.axes[0].set_title(f"{axis} servo, 10 deg step (cf. Fig. {7 if axis == 'yaw' else 6})")
        component_figures.append(w.figure(fig, f"servo_step_{axis}"))
    tick(0.05)

    # 3. Linear loops, tuning.
    designer = Designer(vehicle)
    tick(0.12)
    tunings = {a: designer.tune(a, base=base, raise_on_impossible=False) for a in AXES}
    tuned_gains = base
    for a, t in tunings.items():
        if t.tuned is not None:
            tuned_gains = with_axis(tuned_gains, a, t.tuned.kp, t.tuned.kd)
    (w.folder / "data" / "tuned_gains.toml").write_text(gains_to_toml(tuned_gains), encoding="utf-8")
    tuned_analysis = designer.analyze(tuned_gains)
    tick(0.35)

    analysis_loop = ClosedLoop(vehicle, allocation=designer.allocation, gains=base)
    x0 = designer.model.op.x
    axes_ctx, loop_rows = [], []
    summary["axes"] = {}
    for k, axis in enumerate(AXES):
        plant = designer.model.axis_plant(axis)
        g, gt = getattr(base, axis), getattr(tuned_gains, axis)
        sets = {"Table 3": tunings[axis].base, "tuned": tuned_analysis[axis]}
        gain_pairs = {"Table 3": g, "tuned": gt}
        loop_sys = {label: loop(plant, a.kp, a.kd) for label, a in gain_pairs.items()}
        closed_sys = {label: closed_loop(plant, a.kp, a.kd) for label, a in gain_pairs.items()}
        loops = {label: np.ravel(s.frequency_response(FREQUENCIES_RAD_S).complex) for label, s in loop_sys.items()}
        closed = {label: np.ravel(s.frequency_response(FREQUENCIES_RAD_S).complex) for label, s in closed_sys.items()}
        wm = axis_frequencies(axis)
        measured = measured_response(analysis_loop, axis, wm, x0=x0)
        linear_at_wm = np.ravel(closed_sys["Table 3"].frequency_response(wm).complex)
        bode = plot_loop_bode(sets, FREQUENCIES_RAD_S, loops, closed, measured=(wm, measured))
        bode.axes[0].set_title(f"{axis}: loop L = [kp, kd] P and closed loop T", fontsize=10)
        figs = [w.figure(bode, f"bode_{axis}")]
        w.csv(f"bode_{axis}", ["omega_rad_s", "L_table3_re", "L_table3_im", "T_table3_re", "T_table3_im"],
              zip(FREQUENCIES_RAD_S, loops["Table 3"].real, loops["Table 3"].imag, closed["Table 3"].real,
                  closed["Table 3"].imag))
        w.csv(f"measured_response_{axis}", ["omega_rad_s", "T_re", "T_im", "T_linear_re", "T_linear_im"],
              zip(wm, measured.real, measured.imag, linear_at_wm.real, linear_at_wm.imag))
        # Linear against nonlinear 1 deg step.
        duration = 25.0 if axis == "yaw" else 5.0
        ref = np.zeros(3)
        ref[k] = math.radians(1.0)
        flight = analysis_loop.fly(ref, duration, x0=x0)
        if tunings[axis].base.stable:
            lin = np.ravel(control.step_response(closed_sys["Table 3"], T=flight.t).outputs)
        else:  # a diverging linear step says nothing a plot could show
            lin = np.full(flight.t.size, np.nan)
        nonlin = np.degrees(flight.attitude[:, k])
        finite = np.isfinite(lin) & (np.abs(lin) < 1e3)
        diff = float(np.max(np.abs(lin[finite] - nonlin[finite]))) if finite.all() else math.inf
        curves = {"nonlinear flight": nonlin}
        if finite.all():
            curves["linear model"] = lin
        figs.append(w.figure(plot_steps(flight.t, curves, reference_deg=1.0, ylabel=f"{axis} [deg]"), f"step_{axis}"))
        w.csv(f"step_{axis}", ["t_s", "nonlinear_deg", "linear_deg"], zip(flight.t, nonlin, lin))
        poles = tunings[axis].base.poles
        slow = poles[np.argsort(-poles.real)][:4]
        note = None
        if not tunings[axis].base.stable:
            note = (f"The sampled linear {axis} loop with these gains is unstable: a closed-loop pole beyond z = -1 "
                    "(a sign-alternating mode at the 500 Hz Nyquist rate; the legs' reaction torque answers within "
                    "one sample). The nonlinear flight is stable: the servos' voltage limit and friction cap the legs' "
                    "acceleration. Below a few rad/s the linear and measured responses still agree.")
        axes_ctx.append({"name": axis, "figures": figs, "step_diff_deg": diff, "note": note,
                         "poles": ", ".join(f"{p.real:.3g}{p.imag:+.3g}j" for p in slow)})
        for label, a in sets.items():
            loop_rows.append({"axis": axis, "label": label, "kp": _fmt(a.kp, 4), "kd": _fmt(a.kd, 4),
                              "gm": _fmt(a.gain_margin_db, 1), "pm": _fmt(a.phase_margin_deg, 1),
                              "wc": _fmt(a.crossover_rad_s, 3), "dm": _fmt(a.disk_margin, 3),
                              "bw": _fmt(a.bandwidth_rad_s, 3), "ts": _fmt(a.step.get("SettlingTime"), 2),
                              "stable": "yes" if a.stable else "no"})
        summary["axes"][axis] = {
            "table3": tunings[axis].base.to_dict(), "tuned": tuned_analysis[axis].to_dict(),
            "tuning_error": tunings[axis].error, "linear_vs_nonlinear_step_max_diff_deg": diff,
            "measured_response": [{"omega_rad_s": float(om), "magnitude": float(abs(z)),
                                   "phase_deg": float(np.degrees(np.angle(z)))} for om, z in zip(wm, measured)],
        }
        tick(0.35 + 0.2 * (k + 1) / 3)

    # 4. Table 3 against tuned, in the nonlinear flight.
    from .loopshaping import AXIS_PATTERN

    patterns = sorted(set(AXIS_PATTERN.values()))
    default_loop = ClosedLoop(vehicle, gains=base)  # also flies Table 4 below
    comparison = nonlinear_comparison(vehicle, {"Table 3": base, "tuned": tuned_gains}, patterns, duration=flight_s,
                                      loops={"Table 3": default_loop})
    tuning_rows, tuning_notes = [], []
    summary["tuning"] = {}
    for k, axis in enumerate(AXES):
        p = AXIS_PATTERN[axis]
        for label, gset in (("Table 3", base), ("tuned", tuned_gains)):
            m = comparison[label][p].metrics(tail_s=5.0)[axis]
            a = tunings[axis].base if label == "Table 3" else tuned_analysis[axis]
            tuning_rows.append({"axis": axis, "label": label, "kp": _fmt(getattr(gset, axis).kp, 4),
                                "kd": _fmt(getattr(gset, axis).kd, 4), "pm": _fmt(a.phase_margin_deg, 1),
                                "pattern": p, **_metric_row(m)})
        if tunings[axis].error:
            tuning_notes.append(f"{axis}: Table 3's gains kept. {tunings[axis].error}")
        summary["tuning"][axis] = {
            "table3_gains": {"kp": getattr(base, axis).kp, "kd": getattr(base, axis).kd},
            "tuned_gains": {"kp": getattr(tuned_gains, axis).kp, "kd": getattr(tuned_gains, axis).kd},
            "pattern": p,
            "table3_nonlinear": comparison["Table 3"][p].metrics(tail_s=5.0)[axis].to_dict(),
            "tuned_nonlinear": comparison["tuned"][p].metrics(tail_s=5.0)[axis].to_dict(),
            "error": tunings[axis].error,
        }
    tick(0.7)

    # 5. Table 4.
    table4_rows, table4_figures = [], []
    summary["table4"] = {}
    metric_rows = []
    for i, p in enumerate(sorted(TABLE4)):
        r = default_loop.fly(np.radians(TABLE4[p]), flight_s)
        pitch, roll, yaw = TABLE4[p]
        table4_figures.append(w.figure(plot_flight(r, f"Pattern {p} (cf. Fig. {11 + p}): pitch {pitch:g}, roll {roll:g}, "
                                                      f"yaw {yaw:g} deg; allocation {r.allocation}"), f"pattern_{p}"))
        metrics = r.metrics(tail_s=5.0)
        summary["table4"][str(p)] = {"reference_deg": dict(zip(AXES, TABLE4[p])),
                                     "metrics": {a: m.to_dict() for a, m in metrics.items()},
                                     "allocation": r.allocation_summary()}
        for axis, m in metrics.items():
            table4_rows.append({"pattern": p, "axis": axis, "ref": _fmt(m.reference_deg, 0), **_metric_row(m)})
            metric_rows.append([p, axis, m.reference_deg, m.rise_time_s, m.overshoot_pct, m.settling_time_s,
                                m.steady_state_error_deg, m.max_tail_error_deg, m.max_other_axes_deg])
        tick(0.7 + 0.2 * (i + 1) / len(TABLE4))
    w.csv("table4_metrics", ["pattern", "axis", "reference_deg", "rise_time_s", "overshoot_pct", "settling_time_s",
                             "steady_state_error_deg", "max_tail_error_deg", "max_other_axes_deg"], metric_rows)

    # 6. Reachable CoG set.
    nlp = NlpAllocation(params)
    sets = [nlp_reachable_set(nlp), rule_reachable_set(params)]
    reach_figures = [w.figure(plot_reachable_sets(sets), "reachable_cog")]
    reach_rows = [{"label": s.label, "area": _fmt(s.area_m2 * 1e6, 1),
                   "x": f"{s.x_range_m[0] * 1e3:.2f} to {s.x_range_m[1] * 1e3:.2f}",
                   "y": f"{s.y_range_m[0] * 1e3:.2f} to {s.y_range_m[1] * 1e3:.2f}"} for s in sets]
    summary["reachable"] = {s.label: {**s.to_dict(), "torque_authority": torque_authority(params, s)} for s in sets}
    tick(0.97)

    context = {
        "vehicle": params.name, "description": params.description, "model_path": str(params.path),
        "gains_source": source, "version": __version__, "parameters": records,
        "component_figures": component_figures, "pose_roll_deg": LINEAR_POSE_ROLL_DEG, "loop_rows": loop_rows,
        "axes": axes_ctx, "tuning_rows": tuning_rows, "tuning_notes": tuning_notes, "allocation": "nlp",
        "table4_rows": table4_rows, "table4_figures": table4_figures, "reach_rows": reach_rows,
        "reach_figures": reach_figures,
    }
    return summary, context
