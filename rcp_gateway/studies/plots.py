"""Plots of the studies (matplotlib, Agg): delay study, worst-case inputs, sweep heat map.

Each function takes the study's JSON-able dict, writes a PNG (path or file object) and
returns it; `rcp_gateway.studies.report_html` inlines the same figures as base64.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from rcp_gateway.evaluation.metrics import YRR_LIMIT_1_PCT, YRR_LIMIT_2_PCT
from rcp_gateway.evaluation.text import plural
from rcp_gateway.wire.codec import WHEELS

DEG = math.pi / 180.0


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path):
    if isinstance(path, (str, Path)):
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, format="png")
    _plt().close(fig)
    return path


COLORS = {"none": "0.5", "yaw-rate": "tab:blue", "lateral-force": "tab:red"}
CASE_STYLE = {"imu": "-", "hub": ":", "both": "--"}


def plot_delay(data: dict, path):
    """YRR@1.0 s, max sideslip and yaw-rate RMSE over the added delay, per case and algorithm."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    quantities = (("yaw_rate_ratio_1_00", "yaw rate ratio @COS+1.0 s [%] (limit 35)"),
                  ("sideslip_max_deg", "max |sideslip| after BOS [deg]"),
                  ("yaw_rate_rmse_dps", "yaw-rate error RMS after BOS [deg/s]"))
    for ax, (key, label) in zip(axes, quantities):
        for c in data["cases"]:
            for a in data["algorithms"]:
                rs = sorted((r for r in data["rows"] if r["case"] == c and r["algorithm"] == a and not r.get("error")),
                            key=lambda r: r["delay_ms"])
                ax.plot([r["delay_ms"] for r in rs], [r[key] for r in rs], CASE_STYLE.get(c, "-"), marker="o",
                        ms=3, color=COLORS.get(a), label=f"{a}, +{c} delay")
        if key == "yaw_rate_ratio_1_00":
            ax.axhline(35.0, color="k", lw=0.8, ls="--")
            ax.axhspan(1.48, 5.4, color="tab:green", alpha=0.15, label="thesis Table 3.2 (yaw-rate ESC)")
        ax.set_xlabel("added sensor delay [ms]")
        ax.set_title(label, fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    from rcp_gateway.lockstep.run_plots import run_title
    fig.suptitle(run_title("sine-with-dwell", {"amplitude_deg": data["amplitude_deg"]}, data["seed"], None)
                 + ": added sensor delays", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def _swd_run(steer_params: dict, algorithm: str):
    from rcp_gateway.studies.worst_case import GeneralisedSwdSteer, PARAM_NAMES, make_steer_maneuver
    from rcp_gateway.lockstep.simulate import simulate
    steer = GeneralisedSwdSteer(**{k: steer_params[k] for k in PARAM_NAMES})
    return simulate(make_steer_maneuver(steer), algorithm, evaluate_as="sine-with-dwell")


def _swd_history(steer_params: dict, algorithm: str, swd: bool = False):
    return _swd_run(steer_params, algorithm).truth


def _fmvss_lines(ax, fm: dict | None, legend: bool = True) -> None:
    """BOS, COS, COS+1.0 s, COS+1.75 s of the evaluation (metrics.fmvss126), as the run plot draws them."""
    from rcp_gateway.lockstep.run_plots import FMVSS_LINES, fmvss_times
    if not fm:
        return
    for (label, col, ls), t in zip(FMVSS_LINES, fmvss_times(fm).values()):
        ax.axvline(t, color=col, ls=ls, lw=0.9, gid=f"fmvss:{label}", label=label if legend else None)


def _yaw_rate_limits(ax, fm: dict | None, t_end: float, color) -> None:
    """The 35 % / 20 % limits of the evaluation's first peak (run_plots.yaw_rate_limits)."""
    from rcp_gateway.lockstep.run_plots import yaw_rate_limits
    if not fm:
        return
    for t0, t1, pct, level in yaw_rate_limits(fm, t_end):
        ax.plot([t0, t1], [level, level], color=color, ls=(0, (4, 2)), lw=1.4, gid=f"limit:{pct:g}",
                label=f"FMVSS limit {YRR_LIMIT_1_PCT:g} % / {YRR_LIMIT_2_PCT:g} % of first peak" if pct == YRR_LIMIT_1_PCT else None)


def plot_worst_case(data: dict, path):
    """Per search: the SwD and the worst input, and the yaw rate / sideslip / roll of both
    algorithms on the worst input (re-run: each run is deterministic)."""
    plt = _plt()
    searches = data["searches"]
    fig, axes = plt.subplots(len(searches), 4, figsize=(15, 3.4 * len(searches)), squeeze=False)
    for row, (a, s) in zip(axes, searches.items()):
        swd_truth = _swd_history(s["swd"]["input"], a)
        res = {b: _swd_run(s["best"]["input"], b) for b in data["cross"][a]}
        runs = {b: r.truth for b, r in res.items()}
        fm = res[a].evaluation.get("fmvss126")
        ax = row[0]
        ax.plot(swd_truth["t"], swd_truth["steering_wheel_angle"] / DEG, "k:", label="SwD 270 deg")
        tr = runs[a]
        ax.plot(tr["t"], tr["steering_wheel_angle"] / DEG, "k-", label=f"worst for {a}")
        ax.set_ylabel("steering wheel [deg]")
        ax.set_title(f"worst case for {a}: cost {s['best']['cost']:.2f} (SwD {s['swd']['cost']:.2f})", fontsize=9)
        for k, axx in enumerate(row):
            _fmvss_lines(axx, fm, legend=k == 0)  # of the worst input, for its own algorithm
        _yaw_rate_limits(row[1], fm, float(runs[a]["t"][-1]), COLORS.get(a))
        ax.legend(fontsize=7)
        for ax, key, label in ((row[1], "yaw_rate", "yaw rate [deg/s]"), (row[2], "sideslip", "sideslip [deg]"),
                               (row[3], "roll", "roll [deg]")):
            for b, tr in runs.items():
                ax.plot(tr["t"], tr[key] / DEG, color=COLORS.get(b), label=f"{b} on this input")
            ax.plot(swd_truth["t"], swd_truth[key] / DEG, color=COLORS.get(a), ls=":", label=f"{a} on the SwD")
            ax.set_title(label, fontsize=9)
            ax.grid(alpha=0.3)
        row[1].legend(fontsize=7)
        for ax in row:
            ax.set_xlabel("t [s]")
    from rcp_gateway.studies.worst_case import make_steer_maneuver
    from sim_plant.params import load_vehicle
    speed = make_steer_maneuver.__defaults__[0]       # the speed every search run starts at
    fig.suptitle(f"worst-case steering input (bounded generalised Sine with Dwell), {speed:g} km/h, "
                 f"mu {load_vehicle('suv-thesis').tyre.friction:g} (vehicle file), vehicle suv-thesis, "
                 f"re-run with seed 0; lines: BOS, COS, COS+1.0 s, COS+1.75 s of the worst input", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    return _save(fig, path)


def plot_worst_case_history(data: dict, path):
    """Cost of every evaluation in search order (starts, then the local searches)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for a, s in data["searches"].items():
        c = [h["cost"] for h in s["history"]]
        ax.plot(c, ".", color=COLORS.get(a), alpha=0.5, label=f"{a}: each run")
        ax.plot(np.maximum.accumulate(c), "-", color=COLORS.get(a), label=f"{a}: best so far")
        ax.axhline(s["swd"]["cost"], color=COLORS.get(a), ls=":", lw=0.8)
    ax.set_xlabel("evaluation (closed-loop run)")
    ax.set_ylabel("cost J")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def plot_sweep_heatmap(data: dict, path, value: str = "sideslip_max_deg"):
    """Heat map of `value` over the first two varied parameters, one panel per algorithm
    (other parameters: the mean over their values)."""
    plt = _plt()
    varied = data["varied"]
    if not varied:
        raise ValueError("the sweep varies nothing")
    kx = varied[0]
    ky = varied[1] if len(varied) > 1 else None
    algs = data["algorithms"]
    rows = [r for r in data["rows"] if not r.get("error") and r.get(value) is not None]
    xs = sorted({r[kx] for r in rows})
    ys = sorted({r[ky] for r in rows}) if ky else [None]
    fig, axes = plt.subplots(1, len(algs), figsize=(4.6 * len(algs), 3.8), squeeze=False)
    vals = [float(r[value]) for r in rows] or [0.0]
    vmin, vmax = min(vals), max(vals)
    for ax, a in zip(axes[0], algs):
        grid = np.full((len(ys), len(xs)), np.nan)
        for j, yv in enumerate(ys):
            for i, xv in enumerate(xs):
                v = [float(r[value]) for r in rows if r["algorithm"] == a and r[kx] == xv and (ky is None or r[ky] == yv)]
                if v:
                    grid[j, i] = np.mean(v)
        im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis", vmin=vmin, vmax=vmax)
        ax.set_xticks(range(len(xs)), [f"{v:g}" if isinstance(v, float) else str(v) for v in xs], fontsize=7)
        ax.set_yticks(range(len(ys)), [f"{v:g}" if isinstance(v, float) else str(v) for v in ys] if ky else [""],
                      fontsize=7)
        for j in range(len(ys)):
            for i in range(len(xs)):
                if np.isfinite(grid[j, i]):
                    ax.text(i, j, f"{grid[j, i]:.2f}", ha="center", va="center", fontsize=7, color="w")
        ax.set_xlabel(kx)
        ax.set_ylabel(ky or "")
        others = [k for k in varied if k not in (kx, ky)]
        ax.set_title(f"{a}: {value}" + (" (mean over " + ", ".join(others) + ")" if others else ""), fontsize=8)
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.suptitle(f"sweep {Path(str(data.get('source', ''))).name}: {data.get('maneuver', '')}, "
                 f"{plural(len(data.get('points') or []), 'point')} ({data.get('mode', '')}), {value}", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    return _save(fig, path)


def rerun(run: dict):
    """The closed loop of one `simulate --json` run again, from its recorded inputs (every run is
    deterministic): lockstep.simulate.rerun. A JSON without its vehicle (written before simulate
    recorded it): the default one (the title says so)."""
    from rcp_gateway.lockstep.simulate import rerun as _rerun
    return _rerun(run)


def run_figure(run: dict, result=None):
    """The figure of one `simulate --json` run (result: its re-run, made here if not given):
    steering, yaw rate with its reference and the FMVSS 126 limits, sideslip, axle forces,
    wheel pressures, and the intervention spans of the active algorithm and of each shadow."""
    from rcp_gateway.lockstep.run_plots import run_title, runs_figure
    res = result if result is not None else rerun(run)
    title = run_title(run["maneuver"], run.get("maneuver_params"), run.get("seed", 0), run.get("vehicle"),
                      vehicle_recorded="vehicle" in run, inputs=run)
    return runs_figure({run["algorithm"]: res}, title + "; re-run of the JSON's inputs")


def plot_run(run: dict, path, result=None):
    """Time histories of one `simulate --json` run, re-run from its recorded inputs."""
    return _save(run_figure(run, result), path)


MAX_TIMELINE_LOGS = 12


def plot_compare_timeline(data: dict, path):
    """`compare --json`: per log (the first MAX_TIMELINE_LOGS), one row per algorithm with its
    intervention spans, in s from the log's first cycle; not-applicable algorithms say so."""
    from matplotlib.patches import Patch
    from rcp_gateway.lockstep.run_plots import Style
    plt = _plt()
    logs = (data.get("logs") or [])[:MAX_TIMELINE_LOGS]
    algs = list(data.get("algorithms") or [])
    style = Style(algs)
    fig, axes = plt.subplots(max(1, len(logs)), 1, figsize=(11, 0.6 + (0.35 * len(algs) + 0.5) * max(1, len(logs))),
                             squeeze=False)
    for ax, log in zip(axes[:, 0], logs):
        t0 = float(log.get("start_s") or 0.0)
        for k, a in enumerate(algs):
            y = len(algs) - 1 - k
            r = (log.get("algorithms") or {}).get(a) or {}
            if r.get("applicable") is False:
                ax.text(0.01, y, "not applicable", transform=ax.get_yaxis_transform(), fontsize=7, va="center")
                continue
            spans = [(e["start"] - t0, e["end"] - e["start"]) for e in r.get("episodes") or []]
            ax.broken_barh(spans, (y - 0.38, 0.76), facecolors=style.color[a], alpha=0.75, gid=f"episode:{a}")
        ax.set_yticks(range(len(algs)), list(reversed(algs)), fontsize=7)
        ax.set_ylim(-0.6, len(algs) - 0.4)
        ax.set_xlim(0, max(float(log.get("duration_s") or 0.0), 0.1))
        ax.set_title(Path(str(log.get("path", ""))).name, fontsize=8)
        ax.grid(True, axis="x", alpha=0.3)
    axes[-1, 0].set_xlabel("time from the log's first cycle [s]")
    axes[0, 0].legend(handles=[Patch(color=style.color[a], alpha=0.75, label=f"{a} intervening") for a in algs],
                      fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    fig.tight_layout()
    return _save(fig, path)
