"""The report's figures, laid out like the paper's (issue 7). PNG through matplotlib's Agg canvas.

Owner: H9. Each function takes the series of one run (tools/timeseries.py) and writes PNG files; it returns
their paths. No pyplot (no global state, no display): `matplotlib.figure.Figure` renders with Agg.
Times on the x axes are mission time (s since tracking began) for the tracking experiments and simulated
time for the fixture experiments. World z up, EE attitude as roll/pitch/yaw (R = R_z R_y R_x), degrees.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from famdq_tools.timeseries import tracking_mask

_AXES = ("x", "y", "z")
_ANGLES = ("roll", "pitch", "yaw")
_DPI = 110


def _figure(w_in: float, h_in: float):
    from matplotlib.figure import Figure
    return Figure(figsize=(w_in, h_in), dpi=_DPI, layout="constrained")


def _save(fig, path: Path) -> Path:
    fig.savefig(path, format="png")
    return path


def _window_rows(series, window_s, pad_s: float = 2.0) -> np.ndarray:
    """Rows from pad_s before the window to its end (all reference rows when the window is unknown)."""
    mask = tracking_mask(series, None)
    if window_s is not None:
        t = series["t_s"]
        mask &= (t >= window_s[0] - pad_s) & (t <= window_s[1])
    return mask


def _mark_window(axes, series, rows, window_s) -> None:
    """A dotted vertical line where the metrics window starts (what is left of it is not scored)."""
    if window_s is None or not rows.any():
        return
    offset = series["t_s"][rows] - series["mission_t_s"][rows]
    offset = offset[np.isfinite(offset)]
    if len(offset):
        for ax in axes:
            ax.axvline(window_s[0] - float(offset[0]), color="0.5", ls=":", lw=1.0)


def _bound_lines(ax, limit: float) -> None:
    ax.axhline(limit, color="0.4", ls="--", lw=0.8)
    ax.axhline(-limit, color="0.4", ls="--", lw=0.8)


def plot_circle(series: dict, window_s, out_dir: Path, prefix: str = "circle") -> list[Path]:
    """Fig. 1: XY trajectory against the reference. Fig. 2: position errors and EE attitude over time."""
    out_dir = Path(out_dir)
    rows = _window_rows(series, window_s)
    p, r = series["p_w"][rows], series["p_ref_w"][rows]
    t = series["mission_t_s"][rows]
    fig = _figure(5.0, 5.0)
    ax = fig.add_subplot()
    ax.plot(r[:, 0], r[:, 1], "k--", lw=1.0, label="reference")
    ax.plot(p[:, 0], p[:, 1], "C0", lw=1.2, label="EE (plant truth)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    ax.grid(True, lw=0.3)
    ax.legend(loc="upper right")
    ax.set_title("Circle: trajectory in the XY plane")
    paths = [_save(fig, out_dir / f"{prefix}_xy.png")]

    fig = _figure(8.0, 6.0)
    axes = fig.subplots(2, 1, sharex=True)
    e = p - r
    for k, name in enumerate(_AXES):
        axes[0].plot(t, e[:, k], lw=1.0, label=f"e_{name}")
    _bound_lines(axes[0], 0.05)
    axes[0].set_ylabel("position error (m)")
    axes[0].legend(loc="upper right", ncol=3)
    att, att_ref = series["att_deg"][rows], series["att_ref_deg"][rows]
    for k, name in enumerate(_ANGLES):
        axes[1].plot(t, att[:, k], lw=1.0, color=f"C{k}", label=name)
        axes[1].plot(t, att_ref[:, k], lw=0.8, color=f"C{k}", ls="--")
    _bound_lines(axes[1], 1.5)
    axes[1].set_ylabel("EE attitude (deg; dashed: reference)")
    axes[1].set_xlabel("mission time (s)")
    axes[1].legend(loc="upper right", ncol=3)
    for ax in axes:
        ax.grid(True, lw=0.3)
    _mark_window(axes, series, rows, window_s)
    axes[0].set_title("Circle: position errors (bounds ±0.05 m) and EE attitude (±1.5°); dotted: window start")
    paths.append(_save(fig, out_dir / f"{prefix}_errors.png"))
    return paths


def plot_attitude(series: dict, window_s, out_dir: Path, prefix: str = "attitude") -> list[Path]:
    """Roll, pitch and yaw tracking (truth vs reference) and the position errors with the paper's bounds."""
    out_dir = Path(out_dir)
    rows = _window_rows(series, window_s)
    t = series["mission_t_s"][rows]
    att, att_ref = series["att_deg"][rows], series["att_ref_deg"][rows]
    e = series["p_w"][rows] - series["p_ref_w"][rows]
    fig = _figure(8.0, 8.0)
    axes = fig.subplots(4, 1, sharex=True)
    for k, name in enumerate(_ANGLES):
        axes[k].plot(t, att_ref[:, k], "k--", lw=0.9, label="reference")
        axes[k].plot(t, att[:, k], f"C{k}", lw=1.1, label="EE (plant truth)")
        axes[k].set_ylabel(f"{name} (deg)")
        axes[k].legend(loc="upper right", ncol=2)
    for k, (name, lim) in enumerate(zip(_AXES, (0.08, 0.05, 0.02))):
        axes[3].plot(t, e[:, k], lw=1.0, color=f"C{k}", label=f"e_{name} (±{lim:g} m)")
        axes[3].axhline(lim, color=f"C{k}", ls=":", lw=0.7)
        axes[3].axhline(-lim, color=f"C{k}", ls=":", lw=0.7)
    axes[3].set_ylabel("position error (m)")
    axes[3].set_xlabel("mission time (s)")
    axes[3].legend(loc="upper right", ncol=3)
    for ax in axes:
        ax.grid(True, lw=0.3)
    _mark_window(axes, series, rows, window_s)
    axes[0].set_title("Hover attitude tracking: roll, yaw, coupled roll-yaw; position errors (dotted: window start)")
    return [_save(fig, out_dir / f"{prefix}_tracking.png")]


def plot_torque(series: dict, out_dir: Path, *, attainable_nm: float, paper_nm: float,
                prefix: str = "torque") -> list[Path]:
    """The torque ramp to saturation: sensor reading about x_e, and the module thrusts."""
    out_dir = Path(out_dir)
    t = series["t_s"]
    fig = _figure(8.0, 5.5)
    axes = fig.subplots(2, 1, sharex=True)
    tau = np.asarray(series["torque_x_nm"], dtype=float)
    sign = -1.0 if len(tau) and tau[np.argmax(np.abs(tau))] < 0 else 1.0    # the ramp's direction
    axes[0].plot(t, tau, "C0", lw=1.1, label="sensor τx (0.001 N·m resolution)")
    axes[0].axhline(sign * paper_nm, color="C3", ls="--", lw=0.9, label=f"paper {sign * paper_nm:g} N·m")
    axes[0].axhline(sign * attainable_nm, color="0.3", ls=":", lw=0.9,
                    label=f"attainable {sign * attainable_nm:.3f} N·m")
    axes[0].set_ylabel("torque about x_e (N·m)")
    axes[0].legend(loc="best")
    thrust = series["rotor_thrust_n"]
    if thrust.ndim == 2 and len(thrust):
        axes[1].plot(t, thrust[:, 0], "C1", lw=1.0, label="module 1")
        axes[1].plot(t, thrust[:, 1], "C2", lw=1.0, label="module 2")
    axes[1].set_ylabel("module thrust (N)")
    axes[1].set_xlabel("simulated time (s)")
    axes[1].legend(loc="upper left")
    for ax in axes:
        ax.grid(True, lw=0.3)
    axes[0].set_title("Static torque: ramp to saturation")
    return [_save(fig, out_dir / f"{prefix}_ramp.png")]


def plot_screw(series: dict, out_dir: Path, *, length_m: float, prefix: str = "screw") -> list[Path]:
    """Screw depth, axial force and bit torque during tightening."""
    out_dir = Path(out_dir)
    t = series["t_s"]
    fig = _figure(8.0, 7.0)
    axes = fig.subplots(3, 1, sharex=True)
    axes[0].plot(t, series["screw_depth_m"] * 1000.0, "C0", lw=1.1)
    axes[0].axhline(length_m * 1000.0, color="0.3", ls="--", lw=0.8, label=f"full depth {length_m * 1000:g} mm")
    axes[0].set_ylabel("depth (mm)")
    axes[0].legend(loc="lower right")
    axes[1].plot(t, series["screw_axial_force_n"], "C1", lw=1.0)
    axes[1].set_ylabel("axial force (N)")
    q = np.asarray(series["screw_torque_nm"], dtype=float)
    axes[2].plot(t, q, "C2", lw=1.0)
    axes[2].set_ylabel("bit torque (N·m)")
    turning = q[(series["screw_depth_m"] > 5e-4) & (series["screw_depth_m"] < length_m - 5e-5)]
    if len(turning) and q.max() > 3.0 * max(turning.max(), 1e-3):   # a seating impact would flatten the rest
        top = 1.5 * max(turning.max(), 1e-3)
        axes[2].set_ylim(min(0.0, float(q.min())), top)
        axes[2].annotate(f"seating peak {q.max():.2f} N·m (off scale)", xy=(float(t[int(np.argmax(q))]), top),
                         xytext=(-10, -14), textcoords="offset points", ha="right", fontsize=8)
    axes[2].set_xlabel("simulated time (s)")
    for ax in axes:
        ax.grid(True, lw=0.3)
    axes[0].set_title("Screw driving: depth, axial force and torque")
    return [_save(fig, out_dir / f"{prefix}_driving.png")]


def plot_sweep(rows: list[dict], out_path: Path) -> Path:
    """Bar chart of the robustness sweep: max position error (norm of the per-axis maxima) and max attitude
    error per variant, one group per experiment. rows: {experiment, variant, position_max_m[3], attitude_max_deg[3]}."""
    exps = list(dict.fromkeys(r["experiment"] for r in rows))
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    fig = _figure(9.0, 5.5)
    axes = fig.subplots(2, 1, sharex=True)
    width = 0.8 / max(1, len(exps))
    x = np.arange(len(variants))
    for j, exp in enumerate(exps):
        by_var = {r["variant"]: r for r in rows if r["experiment"] == exp}
        pos = [max(by_var[v]["position_max_m"]) if v in by_var and by_var[v]["position_max_m"] else np.nan
               for v in variants]
        att = [max(by_var[v]["attitude_max_deg"]) if v in by_var and by_var[v]["attitude_max_deg"] else np.nan
               for v in variants]
        xs = x + (j - (len(exps) - 1) / 2) * width
        hatch = ["//" if v in by_var and not by_var[v].get("completed", True) else "" for v in variants]
        axes[0].bar(xs, pos, width, label=exp, color=f"C{j}", hatch=hatch)
        axes[1].bar(xs, att, width, label=exp, color=f"C{j}", hatch=hatch)
    axes[0].set_ylabel("worst-axis max position error (m)")
    axes[1].set_ylabel("worst-axis max attitude error (deg)")
    axes[1].set_xticks(x, variants, rotation=15)
    for ax in axes:
        ax.grid(True, axis="y", lw=0.3)
        ax.legend(loc="upper left")
    axes[0].set_title("Robustness sweep: how the errors degrade (hatched: mission not completed)")
    return _save(fig, Path(out_path))
