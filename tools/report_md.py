"""Writing the report: figures, REPORT.md, report.json and sweep.json from the finished runs (issue 7).

Owner: H9. `write_outputs(out, plan, results, missing, vehicle, meta)` is called by tools/report.py once
every run is done; the runs' series are read back from runs/<experiment>/<variant>/series.npz.
"""

from __future__ import annotations

import json
from pathlib import Path

from famdq_tools import report_plots as plots
from famdq_tools.report_sweep import (EXPERIMENTS, PAPER_MASS_KG, PAPER_TORQUE_NM, PAPER_TORQUE_PER_KG,
                                      SCREW_LENGTH_M, SWEEP, check_bounds)
from famdq_tools.timeseries import load_series

_VARIANT_LABEL = {"nominal": "nominal (report conditions)", **{v.name: v.label for v in SWEEP}}


def _fmt3(v, scale: float = 1.0, nd: int = 3) -> str:
    return ", ".join(f"{x * scale:.{nd}f}" for x in v)


def _figures(name: str, series: dict, m: dict, out: Path, vehicle, plant_thrust_scale: float) -> list[Path]:
    window = m.get("window_s")
    if name == "circle":
        return plots.plot_circle(series, window, out)
    if name == "attitude":
        return plots.plot_attitude(series, window, out)
    if name == "torque":
        return plots.plot_torque(series, out, attainable_nm=vehicle.attainable_torque_x_nm, paper_nm=PAPER_TORQUE_NM)
    if name == "screw":
        return plots.plot_screw(series, out, length_m=SCREW_LENGTH_M)
    return []


def _table_rows(name: str, m: dict, mass_kg: float, vehicle) -> list[tuple[str, str, str]]:
    """(quantity, paper, this project) rows of one experiment's table."""
    pos_max, pos_rms = m["position_error_max_m"], m["position_error_rms_m"]
    att_max, att_rms = m["attitude_error_max_deg"], m["attitude_error_rms_deg"]
    rows = []
    if name in ("circle", "attitude"):
        paper_pos = ("±0.05", "±0.05", "±0.05") if name == "circle" else ("±0.08", "±0.05", "±0.02")
        for k, ax in enumerate("xyz"):
            rows.append((f"position error max {ax} (m)", paper_pos[k], f"{pos_max[k]:.4f}"))
        for k, ax in enumerate("xyz"):
            rows.append((f"position error RMS {ax} (m)", "—", f"{pos_rms[k]:.4f}"))
        for k, ax in enumerate(("roll", "pitch", "yaw")):
            rows.append((f"EE attitude error max {ax} (°)", "±1.5" if name == "circle" else "—", f"{att_max[k]:.3f}"))
        for k, ax in enumerate(("roll", "pitch", "yaw")):
            rows.append((f"EE attitude error RMS {ax} (°)", "—", f"{att_rms[k]:.3f}"))
    amp_ref, amp = m.get("report_extra", {}).get("reference_amplitude_deg"), m.get("report_extra", {}).get("truth_amplitude_deg")
    if name == "attitude" and amp_ref and amp:
        for k, ax in enumerate(("roll", "pitch", "yaw")):
            rows.append((f"EE {ax} amplitude: commanded / reached (°)", ("20", "—", "30")[k],
                         f"{amp_ref[k]:.2f} / {amp[k]:.2f}"))
    tq = float(m["fixture"]["max_torque_nm"])
    if name == "torque":
        rows.append(("maximum torque about x_e (N·m)", f"{PAPER_TORQUE_NM}", f"{tq:.3f}"))
        rows.append(("torque-to-mass (N·m/kg)", f"{PAPER_TORQUE_PER_KG} at {PAPER_MASS_KG} kg",
                     f"{tq / mass_kg:.3f} at {mass_kg:.3f} kg"))
        rows.append(("attainable bound of the model (N·m)", "—", f"{vehicle.attainable_torque_x_nm:.3f}"))
    if name == "screw":
        rows.append(("screw depth reached (mm)", f"{SCREW_LENGTH_M * 1000:g} (driven in)",
                     f"{m['fixture']['screw_depth_m'] * 1000:.2f}"))
        ex = m.get("report_extra", {})
        cont = ex.get("torque_continuous") or {}
        if "screw_torque_max_nm" in ex:
            tight = f"{cont['max_torque_nm']:.3f} while tightening, " if cont else ""
            rows.append(("maximum bit torque (N·m)", "—", f"{tight}{ex['screw_torque_max_nm']:.3f} overall (seating)"))
            rows.append(("maximum axial push (N)", "—", f"{ex['screw_axial_force_max_n']:.2f}"))
        if cont:
            rows.append(("tightening: time, mean bit torque", "continuous torque",
                         f"{cont['tightening_s']:.1f} s, {cont['mean_torque_nm']:.3f} N·m, "
                         f"{100 * cont['fraction_on']:.1f} % of samples on, longest gap {cont['longest_gap_s']:.2f} s"))
    return rows


def _md_table(header: tuple, rows: list[tuple]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return lines


def write_outputs(out: Path, plan, results: dict, missing: dict, vehicle, meta: dict) -> dict:
    """Figures + REPORT.md + report.json + sweep.json. Returns report.json's content."""
    out = Path(out)
    report: dict = {}
    md = ["# FAM-DQ experiments in SITL: the paper vs famdq-link", "",
          f"Generated {meta['generated_utc']} by `famdq report`{' --quick (shortened runs: not the full experiments)' if meta['quick'] else ''}; "
          f"{len(plan)} lock-step runs in {meta['wall_time_s']} s wall time with {meta['jobs']} job(s). "
          "All errors are from the plant's truth (MuJoCo), over each scenario's tracking window.", ""]
    summary, sections, conditions = [], [], []
    nominal_mass = vehicle.total_mass_kg
    for exp in EXPERIMENTS:
        if exp.name not in meta["selected"]:
            continue
        res = results.get(f"{exp.name}/nominal")
        if exp.name in missing or res is None or "error" in res:
            reason = missing.get(exp.name) or (res or {}).get("error", "not run")
            report[exp.name] = {"scenario": exp.scenario, "available": False,
                                "reason" if exp.name in missing else "error": reason}
            summary.append((exp.title, exp.paper, "not available" if exp.name in missing else "run FAILED", "—"))
            sections += [f"## {exp.title}", "",
                         f"**Not available**: {reason}." if exp.name in missing else f"**Run failed**: `{reason}`.", ""]
            continue
        m, extra, cond = res["metrics"], res["extra"], res["conditions"]
        bounds = check_bounds(exp.name, m, attainable_torque_nm=vehicle.attainable_torque_x_nm, extra=extra)
        m = dict(m, bounds=[{"label": b.label, "value": b.value, "limit": b.limit, "passed": b.passed} for b in bounds],
                 report_extra=extra, conditions=cond)
        report[exp.name] = m
        series = load_series(Path(out) / "runs" / exp.name / "nominal" / "series.npz")
        figs = _figures(exp.name, series, m, out, vehicle, cond["plant_thrust_scale"])
        mass_kg = nominal_mass * cond["plant_mass_scale"]
        n_pass = sum(b.passed for b in bounds)
        verdict = "PASS" if n_pass == len(bounds) else "FAIL"
        summary.append((exp.title, exp.paper, f"{verdict} ({n_pass}/{len(bounds)} bounds)",
                        "yes" if m["completed"] else "no" + (" (crashed)" if m["crashed"] else "")))
        sections += [f"## {exp.title}", "", f"Paper: {exp.paper}.", ""]
        sections += _md_table(("quantity", "paper", "this project"), _table_rows(exp.name, m, mass_kg, vehicle))
        sections += ["", "Bounds (issue 7):", ""]
        sections += _md_table(("bound", "limit", "reached", "result"),
                              [(b.label, b.limit, "—" if b.value is None else f"{b.value:.4g}",
                                "pass" if b.passed else "**FAIL**") for b in bounds])
        sections += ["", f"Run: {m['sim_time_s']:.1f} s simulated in {m['wall_time_s']:.1f} s "
                         f"({m['real_time_factor']}× real time), final phase {m.get('final_phase', '?')}, "
                         f"failsafes: {', '.join(m['failsafes']) or 'none'}, window {m.get('window_s')} s "
                         f"({m.get('window_samples', 0)} samples)"
                         + (f", crash: {extra['crash_reason']}" if extra.get("crash_reason") else "") + ".", ""]
        sections += [f"![{p.stem}]({p.name})" for p in figs] + [""]
        conditions.append((exp.name, cond))
    md += ["## Summary", ""]
    md += _md_table(("experiment", "paper's result", "this project", "completed"), summary)
    md += [""] + sections
    md += _sweep_section(out, plan, results, meta)
    md += _conditions_section(conditions, meta)
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    (out / "REPORT.md").write_text("\n".join(md) + "\n", encoding="utf-8")
    return report


def _sweep_section(out: Path, plan, results: dict, meta: dict) -> list[str]:
    rows = []
    for job in plan:
        exp = next(e for e in EXPERIMENTS if e.name == job.experiment)
        if not exp.sweep:
            continue
        res = results.get(job.key, {})
        if "error" in res:
            rows.append({"experiment": job.experiment, "variant": job.variant, "error": res["error"],
                         "position_max_m": [], "attitude_max_deg": []})
            continue
        m = res["metrics"]
        b = check_bounds(job.experiment, m, extra=res["extra"])
        rows.append({"experiment": job.experiment, "variant": job.variant, "completed": m["completed"],
                     "crashed": m["crashed"], "position_max_m": m["position_error_max_m"],
                     "position_rms_m": m["position_error_rms_m"], "attitude_max_deg": m["attitude_error_max_deg"],
                     "attitude_rms_deg": m["attitude_error_rms_deg"], "bounds_passed": sum(x.passed for x in b),
                     "bounds": len(b), "failsafes": m["failsafes"], "crash_reason": res["extra"].get("crash_reason", "")})
    (out / "sweep.json").write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    if not rows:
        return []
    lines = ["## Robustness sweep", "",
             "Circle and attitude again, one change at a time on top of the report's conditions.", ""]
    table = []
    nominal = {r["experiment"]: r for r in rows if r["variant"] == "nominal" and "error" not in r}
    for r in rows:
        if "error" in r:
            table.append((r["experiment"], _VARIANT_LABEL.get(r["variant"], r["variant"]), "run FAILED", "", "", "", ""))
            continue
        nom = nominal.get(r["experiment"])
        ratio = "—"
        if nom and max(nom["position_max_m"]) > 0 and max(nom["attitude_max_deg"]) > 0:
            ratio = (f"{max(r['position_max_m']) / max(nom['position_max_m']):.2f}× / "
                     f"{max(r['attitude_max_deg']) / max(nom['attitude_max_deg']):.2f}×")
        table.append((r["experiment"], _VARIANT_LABEL.get(r["variant"], r["variant"]), _fmt3(r["position_max_m"], nd=4),
                      _fmt3(r["attitude_max_deg"], nd=2),
                      "yes" if r["completed"] else "**no**" + (f" ({r['crash_reason']})" if r["crash_reason"] else ""),
                      f"{r['bounds_passed']}/{r['bounds']}", ratio))
    lines += _md_table(("experiment", "variant", "position error max x, y, z (m)", "attitude error max r, p, y (°)",
                        "completed", "bounds met", "worst-axis max vs nominal (position / attitude)"), table)
    plot_rows = [r for r in rows if "error" not in r]
    if plot_rows:
        path = plots.plot_sweep(plot_rows, out / "sweep.png")
        lines += ["", f"![sweep]({path.name})"]
    return lines + [""]


def _conditions_section(conditions: list, meta: dict) -> list[str]:
    if not conditions:
        return []
    keys = list(conditions[0][1])
    lines = ["## Conditions", "",
             f"Each experiment flies its bundled scenario file with the plant (not the controller's model) changed: "
             f"inertia × {meta['inertia_scale']}, rotor thrust × {meta['thrust_scale']}. Motor lag is always on in "
             "the plant; the module FCs estimate attitude with IMU-grade noise when `imu_noise` is true.", ""]
    lines += _md_table(("condition", *[n for n, _ in conditions]),
                       [(k, *[str(c[k]) for _, c in conditions]) for k in keys])
    return lines + [""]
