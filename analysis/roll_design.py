"""The roll loop's trade-off between linear margins and the friction limit cycle, mapped on a grid.

    python analysis/roll_design.py [--model PATH] [--budget N] [--infeasible N] [--out DIR]

Table 3's roll gains leave the sampled linear loop unstable; the tuner's
designs (PD with a first-order derivative filter) meet the margins but keep
a stick-slip cycle of the roll servos in flight. This script maps how far
that cycle can be pushed down inside the margins and what leaving them buys:

1. a grid over kp (up to the torque bound), kd and the filter time constant
   tf at the analysis pose, each with its linear margins (stable, upward and
   downward gain margin, the phase margin of the crossover nearest -1);
2. the designs that meet the margins (up to a budget, spread over the
   feasible set) and a few stable ones outside them with large kd, flown in
   the nonlinear closed loop on pattern 2 (roll 5 deg) at the analysis's
   operating point; the best few feasible ones also on pattern 6 (25 deg);
3. the best feasible design flown again with the roll servos' Coulomb
   friction ``a2`` scaled down, to show the cycle is the friction's;
4. a table (CSV) of every flight and a figure of the residual oscillation
   against the worst phase margin and against kd, with the Pareto front.
"""

from __future__ import annotations

import argparse
import csv
import math
import re
import tempfile
from pathlib import Path

import numpy as np

import lavctl
from lavctl import TABLE4, AxisGains, Designer, loop_margins, with_axis
from lavctl.linear import COARSE_FREQUENCIES_RAD_S, loop
from lavctl.tuning import DEFAULT_GM_DB
from lavctl.vehicle import resolve_model_path

#: This script's own folder: reports/figures/ is the report's (lavctl report replaces it).
DEFAULT_OUT = Path(__file__).resolve().parent / "out" / Path(__file__).stem
AXIS = "roll"

#: The margins every crossover keeps (as the tuner's): phase margin deg, gain margin dB both ways.
PM_DEG = 45.0
GM_DB = DEFAULT_GM_DB

#: Grid: kp from KP_MIN up to the torque bound (N*m/rad), kd (N*m*s/rad), tf (s; 0 = unfiltered).
KP_MIN = 0.02
KD_RANGE = (0.05, 0.6)
TF_VALUES = (0.0, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.5)


def margins_of(plant, kp, kd, tf) -> dict:
    """Linear margins of one design (fast: no cross-checks, no disk margin)."""
    m = loop_margins(loop(plant, AxisGains(kp, kd, tf)), check=False, disk=False,
                     frequencies=COARSE_FREQUENCIES_RAD_S)
    row = {"kp": kp, "kd": kd, "tf_s": tf, "stable": m.stable, "gm_up_db": m.gain_margin_db,
           "gm_down_db": m.downward_gain_margin_db, "pm_worst_deg": m.phase_margin_deg,
           "pm_worst_rad_s": m.crossover_rad_s, "crossovers_rad_s": [c.frequency_rad_s for c in m.gain_crossovers]}
    if not m.stable:
        why = "unstable"
    else:
        why = []
        if m.phase_margin_deg is None:
            why.append("no gain crossover")
        elif m.phase_margin_deg < PM_DEG:
            why.append(f"PM {m.phase_margin_deg:.1f} deg at {m.crossover_rad_s:.3g} rad/s")
        if m.gain_margin_db is not None and m.gain_margin_db < GM_DB:
            why.append(f"GM {m.gain_margin_db:.1f} dB")
        if m.downward_gain_margin_db is not None and m.downward_gain_margin_db > -GM_DB:
            why.append(f"downward GM {m.downward_gain_margin_db:.1f} dB")
        why = "; ".join(why)
    row["feasible"] = not why
    row["violation"] = why or None
    return row


def grid_margins(plant, kp_max, n_kp=9, n_kd=12, tf_values=TF_VALUES, extra_kp=()) -> list[dict]:
    """Margins of every (kp, kd, tf) of the grid (kp: ``n_kp`` values from KP_MIN to ``kp_max`` and ``extra_kp``)."""
    kps = sorted(set(np.geomspace(KP_MIN, kp_max, n_kp).tolist()) | {float(k) for k in extra_kp if k <= kp_max})
    return [margins_of(plant, float(kp), float(kd), float(tf))
            for kp in kps
            for kd in np.geomspace(*KD_RANGE, n_kd)
            for tf in tf_values]


#: Filter time constants (s) the margins' edge is searched over: finer than the grid's.
EDGE_TF_VALUES = (0.0, *np.geomspace(0.02, 0.5, 11).tolist())


def _pm_score(row) -> float:
    """The worst phase margin of a stable design that keeps the gain margins, else -inf (for a search)."""
    gm_ok = (row["gm_up_db"] is None or row["gm_up_db"] >= GM_DB) and \
        (row["gm_down_db"] is None or row["gm_down_db"] <= -GM_DB)
    return row["pm_worst_deg"] if row["stable"] and gm_ok and row["pm_worst_deg"] is not None else -math.inf


def boundary_designs(plant, kp_values, tf_values=EDGE_TF_VALUES, n_kd=12, iterations=10) -> list[dict]:
    """For every kp, the design on the margins' upper kd edge with the most kd (over ``tf_values``).

    The feasible kd of a (kp, tf) is an interval at best (too little kd fails
    the low-frequency crossover's phase margin, too much the high one's), and
    can be narrower than a grid step. So for each (kp, tf): kd scanned at
    ``n_kd`` points over KD_RANGE; around the scan's best worst phase margin a
    golden-section search for the peak; if the peak meets the margins, kd
    bisected (geometrically) from it, or from the last feasible scan point
    above it, towards the first infeasible one. The bisection keeps the
    feasible end, so every design returned meets the margins. Of each kp's
    edges the one with the most kd is kept.
    """
    kds = np.geomspace(*KD_RANGE, n_kd)
    golden = (math.sqrt(5) - 1) / 2
    out = []
    for kp in sorted(set(kp_values)):
        best = None
        for tf in tf_values:
            scan = [margins_of(plant, kp, float(kd), tf) for kd in kds]
            scores = [_pm_score(r) for r in scan]
            i = int(np.argmax(scores))
            if scores[i] == -math.inf:
                continue
            a, b = math.log(kds[max(i - 1, 0)]), math.log(kds[min(i + 1, n_kd - 1)])
            peak = scan[i]
            c, d = b - golden * (b - a), a + golden * (b - a)
            rc, rd = margins_of(plant, kp, math.exp(c), tf), margins_of(plant, kp, math.exp(d), tf)
            for _ in range(iterations):
                if _pm_score(rc) >= _pm_score(rd):
                    b, d, rd = d, c, rc
                    c = b - golden * (b - a)
                    rc = margins_of(plant, kp, math.exp(c), tf)
                else:
                    a, c, rc = c, d, rd
                    d = a + golden * (b - a)
                    rd = margins_of(plant, kp, math.exp(d), tf)
                peak = max((peak, rc, rd), key=_pm_score)
            if not peak["feasible"]:
                continue
            above = [j for j in range(n_kd) if kds[j] > peak["kd"]]
            bad = [j for j in above if not scan[j]["feasible"]]
            if not bad:
                edge = scan[-1] if above else peak
            else:
                j = bad[0]
                edge = scan[j - 1] if kds[j - 1] > peak["kd"] else peak
                top = float(kds[j])
                for _ in range(iterations):
                    row = margins_of(plant, kp, math.sqrt(edge["kd"] * top), tf)
                    if row["feasible"]:
                        edge = row
                    else:
                        top = row["kd"]
            if best is None or edge["kd"] > best["kd"]:
                best = edge
        if best is not None:
            out.append(best)
    return out


def _select(feasible, outside, budget, n_infeasible, kp_floor, per_kp=3):
    """The designs to fly: within the margins, up to ``budget``; outside them, ``n_infeasible``.

    Within: for every kp the ``per_kp`` with the most kd (where the cycle is
    least), the rest of the budget spread over the others. Outside: the stable
    designs with more kd than any feasible one, for each (kp, kd) the filter
    with the best worst phase margin (the nearest to feasible); two thirds
    spread over those with kp at least ``kp_floor`` (as the tuner keeps it),
    a third over the rest.
    """
    top = []
    for kp in sorted({r["kp"] for r in feasible}):
        top += sorted((r for r in feasible if r["kp"] == kp), key=lambda r: (-r["kd"], r["tf_s"]))[:per_kp]
    top = sorted(top, key=lambda r: -r["kd"])[:budget]
    within = top + _spread([r for r in feasible if r not in top], budget - len(top))
    kd_max = max((r["kd"] for r in feasible), default=0.0)
    nearest = []
    for kp, kd in sorted({(r["kp"], r["kd"]) for r in outside if r["kd"] > kd_max}):
        same = [r for r in outside if (r["kp"], r["kd"]) == (kp, kd) and r["pm_worst_deg"] is not None]
        nearest += sorted(same, key=lambda r: -r["pm_worst_deg"])[:1]
    held = [r for r in nearest if r["kp"] >= kp_floor]
    n_held = min(len(held), n_infeasible - n_infeasible // 3)
    return within, _spread(held, n_held) + _spread([r for r in nearest if r["kp"] < kp_floor], n_infeasible - n_held)


def _spread(rows, n):
    """Up to ``n`` of ``rows``, evenly spaced in their (kd, kp, tf) order."""
    rows = sorted(rows, key=lambda r: (r["kd"], r["kp"], r["tf_s"]))
    if len(rows) <= n:
        return rows
    return [rows[i] for i in np.unique(np.round(np.linspace(0, len(rows) - 1, n)).astype(int))]


def fly(vehicle, setup, base, row, pattern, duration, tail_s) -> dict:
    """One design flown on one Table 4 pattern: the roll step's tail and the actuators' effort."""
    from lavctl import ClosedLoop

    gains = with_axis(base, AXIS, row["kp"], row["kd"], row["tf_s"])
    cl = ClosedLoop(vehicle, gains=gains, allocation=setup["allocation"], compile=False)
    r = cl.fly(np.radians(TABLE4[pattern]), duration, x0=setup["x0"])
    m = r.metrics(tail_s=tail_s)[AXIS]
    a = r.actuator_metrics(tail_s=tail_s)
    sat = a.saturation()
    roll_servos = [s for s in a.servos if s.name.endswith("_roll")]
    return {**row, "pattern": pattern, "residual_pp_deg": m.residual_oscillation_deg,
            "max_tail_error_deg": m.max_tail_error_deg,
            # None: never settled within the band (a cycle wider than the band keeps it out).
            "settling_time_s": m.settling_time_s if math.isfinite(m.settling_time_s) else None,
            "saturated": sat.saturated, "worst_voltage_limit_fraction": sat.worst_fraction,
            "roll_rms_current_A": max(s.rms_current_A for s in roll_servos)}


def pareto_front(flights) -> list[dict]:
    """Unsaturated flights no other beats on both the residual oscillation (less) and the worst PM (more)."""
    pts = [f for f in flights if not f["saturated"] and f["pm_worst_deg"] is not None]
    front = [f for f in pts if not any(g["residual_pp_deg"] <= f["residual_pp_deg"]
                                       and g["pm_worst_deg"] >= f["pm_worst_deg"]
                                       and (g["residual_pp_deg"], g["pm_worst_deg"])
                                       != (f["residual_pp_deg"], f["pm_worst_deg"])
                                       for g in pts)]
    return sorted(front, key=lambda f: f["pm_worst_deg"])


def scaled_friction_vehicle(model, factor, workdir):
    """The vehicle of ``model`` with the roll servos' Coulomb friction ``a2`` times ``factor``."""
    text = Path(resolve_model_path(model)).read_text(encoding="utf-8")
    head, sep, rest = text.partition("[servo.roll]")
    section, nxt, tail = rest.partition("\n[")
    pattern = re.compile(r"^(a2\s*=\s*\{\s*value\s*=\s*)([-+0-9.eE]+)", re.M)
    found = pattern.search(section)
    if not sep or found is None:
        raise ValueError(f"no [servo.roll] a2 value in {resolve_model_path(model)}")
    a2 = float(found.group(2))
    section = pattern.sub(lambda g: f"{g.group(1)}{a2 * factor!r}", section, count=1)
    path = Path(workdir) / f"roll_a2_x{factor:g}.toml"
    path.write_text(head + sep + section + nxt + tail, encoding="utf-8")
    return lavctl.load_vehicle(path), a2


def _csv(path, rows, keys):
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r[k]) for k in keys})
    return Path(path)


FLIGHT_KEYS = ("source", "kp", "kd", "tf_s", "below_kp_floor", "feasible", "violation", "gm_up_db", "gm_down_db",
               "pm_worst_deg", "pm_worst_rad_s",
               "pattern", "residual_pp_deg", "max_tail_error_deg", "settling_time_s", "saturated",
               "worst_voltage_limit_fraction", "roll_rms_current_A")
GRID_KEYS = ("kp", "kd", "tf_s", "stable", "feasible", "violation", "gm_up_db", "gm_down_db", "pm_worst_deg",
             "pm_worst_rad_s")


def plot_trade_off(flights, front, kp_floor=0.0):
    """Residual oscillation against the worst phase margin and against kd; returns the figure.

    Crosses are outside the margins, circles within (grid designs and those
    on the margins' edge); small markers have kp
    below ``kp_floor`` (the rest band's stiffness floor, N*m/rad); the star is
    the tuner's design; red rings are saturated flights.
    """
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 5), sharey=True, layout="constrained")
    for ax, key, label in ((axes[0], "pm_worst_deg", "worst phase margin over the crossovers [deg]"),
                           (axes[1], "kd", "kd [N m s/rad]")):
        for feas, marker, name in ((True, "o", "within the margins"), (False, "x", "outside the margins")):
            pts = [f for f in flights if f["feasible"] == feas and f[key] is not None and f["source"] != "tuner"]
            sc = ax.scatter([f[key] for f in pts], [f["residual_pp_deg"] for f in pts], marker=marker,
                            s=[14 if f["kp"] < kp_floor else 44 for f in pts], c=[f["tf_s"] for f in pts],
                            cmap="viridis", vmin=0, vmax=max(TF_VALUES), label=name)
        tuned = [f for f in flights if f["source"] == "tuner" and f[key] is not None]
        if tuned:
            ax.scatter([f[key] for f in tuned], [f["residual_pp_deg"] for f in tuned], marker="*", s=160,
                       color="tab:orange", edgecolors="k", label="tuner's linear design")
        sat = [f for f in flights if f["saturated"] and f[key] is not None]
        if sat:
            ax.scatter([f[key] for f in sat], [f["residual_pp_deg"] for f in sat], s=120, facecolors="none",
                       edgecolors="red", label="saturated")
        if key == "pm_worst_deg":
            ax.plot([f[key] for f in front], [f["residual_pp_deg"] for f in front], "k--", lw=1, label="Pareto front")
            ax.axvline(PM_DEG, color="grey", lw=0.8)
        ax.set_xlabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("roll residual oscillation, pattern 2 tail [deg pp]")
    axes[0].set_yscale("log")
    axes[0].legend(fontsize=8)
    fig.colorbar(sc, ax=axes, label="tf [s]", shrink=0.8)
    fig.suptitle(f"Roll PD + filter at the analysis pose: friction cycle against margins "
                 f"(PM >= {PM_DEG:g} deg, GM >= {GM_DB:g} dB)\n"
                 f"small markers: kp below the rest-band floor {kp_floor:.3g} N m/rad", fontsize=10)
    return fig


def _summary(f):
    return None if f is None else {k: f[k] for k in ("source", "kp", "kd", "tf_s", "feasible", "violation", "gm_up_db",
                                                      "gm_down_db", "pm_worst_deg", "pm_worst_rad_s",
                                                      "residual_pp_deg", "max_tail_error_deg", "settling_time_s",
                                                      "saturated", "roll_rms_current_A")}


def run(model=None, *, n_kp=9, n_kd=12, tf_values=TF_VALUES, budget=40, n_infeasible=10, n_best=3, include_tuner=True,
        boundary=True, duration=30.0, tail_s=5.0, friction_factors=(0.5, 0.25), out_dir=DEFAULT_OUT, plot=False,
        progress=None) -> dict:
    """Map the roll design trade-off (see the module docstring).

    Parameters
    ----------
    model : str or Path, optional
        Vehicle file; default the prototype.
    n_kp, n_kd, tf_values
        The grid: ``n_kp`` kp from KP_MIN to the torque bound (and the
        rest-band floor), ``n_kd`` kd over KD_RANGE, filter time constants, s.
    budget, n_infeasible
        How many designs within the margins (at most) and outside them to fly.
    n_best : int
        How many of the best feasible designs also fly pattern 6.
    include_tuner : bool
        Also fly the tuner's linear design (``Designer.tune``).
    boundary : bool
        Also fly, for every kp, the design on the margins' edge with the most
        kd (:func:`boundary_designs`; outside the budget).
    duration, tail_s : float
        Flight length and the final window the metrics are taken over, s.
    friction_factors : sequence of float
        Factors on the roll servos' ``a2`` the best feasible design flies with.

    Returns
    -------
    dict
        ``grid`` (margins of every grid design), ``flights`` (pattern 2, one
        dict per design: its margins and flight figures), ``front`` (the
        Pareto front of the unsaturated flights: residual oscillation against
        worst phase margin), ``best_feasible`` / ``best_overall`` (smallest
        residual oscillation among the unsaturated flights within the margins
        / among all unsaturated ones; None when there is none), ``pattern6``
        (the best ``n_best`` feasible designs on pattern 6), ``friction``
        (the best feasible design with ``a2`` scaled: factor, a2 N*m,
        flight), ``best_feasible_above_kp_floor`` (the same with kp at least
        ``kp_floor``, the servos' rest-band stiffness floor, N*m/rad, the
        tuner's lower bound), ``kp_max`` (the torque bound's kp, N*m/rad), ``message``,
        ``tables`` and ``figures`` (paths written; figures only when ``plot``).
    """
    vehicle = lavctl.load_vehicle(model)
    designer = Designer(vehicle)
    plant = designer.model.axis_plant(AXIS)
    lim = designer.limits(AXIS)
    kp_max = lim.torque_bound_N_m / lim.amplitude_rad
    grid = grid_margins(plant, kp_max, n_kp, n_kd, tf_values, extra_kp=(lim.kp_min,))
    feasible = [r for r in grid if r["feasible"]]
    # The other side of the front: stable but outside the margins, with the most kd.
    within, outside = _select(feasible, [r for r in grid if r["stable"] and not r["feasible"]], budget, n_infeasible,
                              lim.kp_min)
    chosen = [r | {"source": "grid"} for r in within + outside]
    # The tuner lands just above the rest band's floor: the edge there, finer.
    edge_kp = {r["kp"] for r in grid} | {lim.kp_min * f for f in (1.05, 1.1, 1.2)}
    edges = boundary_designs(plant, {k for k in edge_kp if k <= kp_max}) if boundary else []
    chosen += [r | {"source": "edge"} for r in edges]
    if include_tuner:
        t = designer.tune(AXIS).tuned
        chosen.append(margins_of(plant, t.kp, t.kd, t.tf) | {"source": "tuner"})
    setup = designer.flight_setup()
    base = vehicle.params.gains
    flights = []
    for i, row in enumerate(chosen):
        flights.append(fly(vehicle, setup, base, row, 2, duration, tail_s))
        if progress is not None:
            progress(f"{i + 1}/{len(chosen)} kp {row['kp']:.3g} kd {row['kd']:.3g} tf {row['tf_s']:.3g}: "
                     f"{flights[-1]['residual_pp_deg']:.3f} deg pp")
    ok = [f for f in flights if not f["saturated"]]
    for f in flights:
        f["below_kp_floor"] = f["kp"] < lim.kp_min
    ok_feasible = sorted((f for f in ok if f["feasible"]), key=lambda f: f["residual_pp_deg"])
    best_feasible = ok_feasible[0] if ok_feasible else None
    # Below the rest band's stiffness floor a leg may stay stuck off target: small cycle, large offset.
    held = [f for f in ok_feasible if not f["below_kp_floor"]]
    best_feasible_held = held[0] if held else None
    best_overall = min(ok, key=lambda f: f["residual_pp_deg"]) if ok else None
    pattern6 = [fly(vehicle, setup, base, f, 6, duration, tail_s) for f in ok_feasible[:n_best]]
    friction = []
    if best_feasible is not None and friction_factors:
        with tempfile.TemporaryDirectory() as tmp:
            for factor in friction_factors:
                v, a2 = scaled_friction_vehicle(model, factor, tmp)
                d = Designer(v)
                friction.append({"factor": factor, "a2_N_m": a2 * factor, "a2_nominal_N_m": a2,
                                 "flight": fly(v, d.flight_setup(), v.params.gains, best_feasible, 2, duration,
                                               tail_s)})
    front = pareto_front(flights)
    parts = [f"{len(grid)} designs, {len(feasible)} within PM >= {PM_DEG:g} deg and GM >= {GM_DB:g} dB; "
             f"{len(flights)} flown on pattern 2 ({len(ok)} unsaturated)"]
    if best_feasible is not None:
        parts.append(f"least cycle within the margins {best_feasible['residual_pp_deg']:.3f} deg pp "
                     f"(kp {best_feasible['kp']:.3g}, kd {best_feasible['kd']:.3g}, tf {best_feasible['tf_s']:.3g} s)")
    else:
        parts.append("no unsaturated flight within the margins")
    if best_feasible_held is not None and best_feasible_held is not best_feasible:
        parts.append(f"with kp >= {lim.kp_min:.3g}: {best_feasible_held['residual_pp_deg']:.3f} deg pp "
                     f"(kp {best_feasible_held['kp']:.3g}, kd {best_feasible_held['kd']:.3g}, "
                     f"tf {best_feasible_held['tf_s']:.3g} s)")
    if best_overall is not None:
        parts.append(f"least of all {best_overall['residual_pp_deg']:.3f} deg pp "
                     f"(kp {best_overall['kp']:.3g}, kd {best_overall['kd']:.3g}, tf {best_overall['tf_s']:.3g} s; "
                     + (best_overall["violation"] or "within the margins") + ")")
    for f in flights:
        if f["source"] == "tuner":
            parts.append(f"the tuner's design (kp {f['kp']:.3g}, kd {f['kd']:.3g}, tf {f['tf_s']:.3g} s): "
                         f"{f['residual_pp_deg']:.3f} deg pp")
    for fr in friction:
        parts.append(f"a2 x{fr['factor']:g}: {fr['flight']['residual_pp_deg']:.3f} deg pp")
    out = {"grid": grid, "flights": flights, "front": front, "best_feasible": _summary(best_feasible),
           "best_overall": _summary(best_overall),
           "best_feasible_above_kp_floor": _summary(best_feasible_held), "kp_floor": lim.kp_min, "pattern6": pattern6,
           "friction": friction, "kp_max": kp_max,
           "message": "; ".join(parts), "tables": [], "figures": []}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    out["tables"].append(_csv(out_dir / "roll_design_flights.csv",
                              flights + pattern6 + [fr["flight"] | {"violation": f"a2 x{fr['factor']:g}"}
                                                    for fr in friction], FLIGHT_KEYS))
    out["tables"].append(_csv(out_dir / "roll_design_grid.csv", grid, GRID_KEYS))
    if plot and flights:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from lavctl.plotting import save_figure

        fig = plot_trade_off(flights, front, lim.kp_min)
        out["figures"].append(save_figure(fig, out_dir / "roll_design.png", dpi=130))
        plt.close(fig)
    return out


def _fmt(v, spec):
    return format("-", ">" + spec.split(".")[0]) if v is None else format(v, spec)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=None, help="vehicle file (default: the built-in prototype)")
    parser.add_argument("--budget", type=int, default=40, help="most designs within the margins to fly")
    parser.add_argument("--infeasible", type=int, default=10, help="designs outside the margins to fly")
    parser.add_argument("--out", default=str(DEFAULT_OUT), help="folder for the table and the figure")
    args = parser.parse_args()
    r = run(args.model, budget=args.budget, n_infeasible=args.infeasible, out_dir=args.out, plot=True,
            progress=lambda s: print(s, flush=True))
    print(f"{'design':<7}{'kp':>7}{'kd':>7}{'tf':>7}{'feas':>6}{'GM up':>7}{'GM dn':>7}{'PM':>7}{'@rad/s':>8}"
          f"{'pp deg':>8}"
          f"{'tail':>7}{'sat':>5}")
    for f in sorted(r["flights"], key=lambda f: f["residual_pp_deg"]):
        print(f"{f['source']:<7}{f['kp']:>7.3f}{f['kd']:>7.3f}{f['tf_s']:>7.3f}{'yes' if f['feasible'] else 'no':>6}"
              f"{_fmt(f['gm_up_db'], '7.1f')}{_fmt(f['gm_down_db'], '7.1f')}{_fmt(f['pm_worst_deg'], '7.1f')}"
              f"{_fmt(f['pm_worst_rad_s'], '8.1f')}{f['residual_pp_deg']:>8.3f}{f['max_tail_error_deg']:>7.3f}"
              f"{'yes' if f['saturated'] else 'no':>5}")
    print("front:", "; ".join(f"PM {f['pm_worst_deg']:.1f} -> {f['residual_pp_deg']:.3f} deg" for f in r["front"]))
    for f in r["pattern6"]:
        print(f"pattern 6: kp {f['kp']:.3g} kd {f['kd']:.3g} tf {f['tf_s']:.3g}: {f['residual_pp_deg']:.3f} deg pp, "
              f"tail error {f['max_tail_error_deg']:.3f} deg")
    print(r["message"])
    for p in r["tables"] + r["figures"]:
        print(f"wrote {p}")


if __name__ == "__main__":
    main()
