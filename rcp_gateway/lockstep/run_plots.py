"""Time-history plots of closed-loop runs (matplotlib, Agg): `demo`'s out/demo.png and the
run plot of `rcp-gateway report`.

The plots only read what the evaluation computed: the FMVSS 126 instants (BOS, COS, COS +
1.0 s, COS + 1.75 s), the first yaw-rate peak and the 35 % / 20 % limits come from
`rcp_gateway.evaluation.metrics.fmvss126` (its result in `evaluation["fmvss126"]`) and its
constants, never recomputed here. Every artist a test looks at has a gid
(`fmvss:BOS`, `limit:<alg>:35`, `pressure:<alg>:<wheel>`, `episode:<row label>`) and every
panel a label (`ax.get_label()`: steering, yaw_rate, sideslip, lateral_force, pressure,
interventions), so tests assert the content, not the pixels.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from rcp_gateway.evaluation.metrics import YRR_LIMIT_1_PCT, YRR_LIMIT_2_PCT, YRR_T1_S, YRR_T2_S
from rcp_gateway.evaluation.text import readable
from rcp_gateway.wire.codec import WHEELS

ALGORITHM_COLORS = {"none": "0.45", "yaw-rate": "tab:blue", "lateral-force": "tab:red", "combined": "tab:green"}
ALGORITHM_STYLES = {"none": (0, (1, 1)), "yaw-rate": "-", "lateral-force": "--", "combined": "-."}
EXTRA_COLORS = ("tab:olive", "tab:pink", "black", "tab:gray")        # plugins: beyond the registry's
EXTRA_STYLES = ((0, (5, 1, 1, 1, 1, 1)), (0, (3, 3)), (0, (8, 2)))
# wheel colours are none of the algorithms' (a wheel's trace is never taken for an algorithm)
WHEEL_COLORS = {"fl": "tab:purple", "fr": "tab:orange", "rl": "tab:brown", "rr": "tab:cyan"}
T1_LABEL, T2_LABEL = f"COS+{YRR_T1_S:.1f} s", f"COS+{YRR_T2_S:.2f} s"     # the standard's spelling
FMVSS_LINES = (("BOS", "0.2", (0, (6, 2))), ("COS", "0.2", "-"),
               (T1_LABEL, "darkred", (0, (2, 2))), (T2_LABEL, "darkred", (0, (1, 2))))
OFF_SCALE = 3.0      # a run whose sideslip exceeds 3x the controlled runs' is drawn off scale (a spin)
DEG = np.pi / 180.0


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


class Style:
    """One colour and one line style per algorithm, stable over a figure (plugins get the spares)."""

    def __init__(self, names):
        self.color, self.style = {}, {}
        k = 0
        for n in names:
            if n in ALGORITHM_COLORS:
                self.color[n], self.style[n] = ALGORITHM_COLORS[n], ALGORITHM_STYLES[n]
            else:
                self.color[n], self.style[n] = EXTRA_COLORS[k % len(EXTRA_COLORS)], EXTRA_STYLES[k % len(EXTRA_STYLES)]
                k += 1


def run_title(maneuver: str, maneuver_params: dict | None, seed, vehicle: str | None,
              vehicle_recorded: bool = True, inputs: Mapping | None = None) -> str:
    """`Sine with Dwell: amplitude 270 deg, 80 km/h, mu 1 (vehicle file), seed 0, vehicle suv-thesis`.

    Speed and friction are the maneuver's as built from its parameters (the defaults where the
    JSON gives none), the friction the vehicle file's where the maneuver sets none. inputs (a
    run JSON, or RunResult.inputs): a gateway rate other than the default 200 Hz and the faults
    and sensor faults, if any, are named too (`gateway 100 Hz, faults drop:0x0D0@1-1.2`)."""
    from sim_plant.maneuvers import make_maneuver
    from sim_plant.params import load_vehicle
    params = dict(maneuver_params or {})
    veh = vehicle or "suv-thesis"
    parts = []
    try:
        man = make_maneuver(maneuver, **params)
    except (ValueError, TypeError, OSError):
        man = None
    amp = params.pop("amplitude_deg", None)
    if amp is None and man is not None:
        amp = man.events.get("amplitude_deg")
    if amp is not None:
        parts.append(f"amplitude {readable(float(amp))} deg")
    speed = params.pop("speed_kph", None) or (man.speed_kph if man is not None else None)
    if speed is not None:
        parts.append(f"{readable(float(speed))} km/h")
    for k in ("mu", "mu_left", "mu_right"):
        params.pop(k, None)
    if man is not None and man.mu_left is not None:
        mu = (f"mu {readable(man.mu_left)}" if man.mu_left == man.mu_right
              else f"split mu {readable(man.mu_left)} left / {readable(man.mu_right)} right")
    else:
        try:
            mu = f"mu {readable(float(load_vehicle(veh).tyre.friction))} (vehicle file)"
        except (ValueError, OSError, AttributeError):
            mu = "mu of the vehicle file"
    parts.append(mu)
    parts += [f"{k.replace('_', ' ')} {readable(v)}" for k, v in params.items()
              if k not in ("factor", "delta_03g_deg", "capped")]
    parts.append(f"seed {seed}")
    parts.append(f"vehicle {veh}" + ("" if vehicle_recorded else " (assumed: not in the JSON)"))
    inputs = inputs or {}
    rate = inputs.get("rate_hz")
    if rate is not None and float(rate) != 200.0:       # lockstep.simulate.DEFAULT_RATE_HZ
        parts.append(f"gateway {readable(float(rate))} Hz")
    for key, label in (("faults", "faults"), ("sensor_faults", "sensor faults")):
        if inputs.get(key):
            parts.append(f"{label} " + " ".join(str(f) for f in inputs[key]))
    name = {"sine-with-dwell": "Sine with Dwell"}.get(maneuver, maneuver)
    return f"{name}: " + ", ".join(parts)


def fmvss_times(fm: Mapping) -> dict[str, float]:
    """The instants of FMVSS 126 as the evaluation found them."""
    cos = float(fm["cos_s"])
    return {"BOS": float(fm["bos_s"]), "COS": cos, T1_LABEL: cos + YRR_T1_S, T2_LABEL: cos + YRR_T2_S}


def yaw_rate_limits(fm: Mapping, t_end: float) -> list[tuple[float, float, float, float]]:
    """(t0, t1, limit %, yaw rate in deg/s in the plot's sign) of the 35 % and 20 % limits:
    a share of the evaluation's first peak, in the reversal direction (the first peak's sign),
    from the instant each applies (COS + 1.0 s, COS + 1.75 s) on."""
    cos, peak = float(fm["cos_s"]), float(fm["first_peak_yaw_rate_dps"])
    s = -int(fm["initial_steer_direction"])         # the reversal direction in the plot's sign
    t1, t2 = cos + YRR_T1_S, cos + YRR_T2_S
    return [(t1, t2, YRR_LIMIT_1_PCT, s * YRR_LIMIT_1_PCT / 100.0 * peak),
            (t2, max(t_end, t2 + 0.25), YRR_LIMIT_2_PCT, s * YRR_LIMIT_2_PCT / 100.0 * peak)]


def _episodes_rows(results: Mapping) -> list[tuple[str, str, list]]:
    """(row label, algorithm, episodes): each run's active algorithm (not 'none'), then its shadows."""
    rows = []
    for name, r in results.items():
        iv = r.interventions
        if name != "none" and name in iv:
            rows.append((name, name, iv[name]["episodes"]))
        for other, v in iv.items():
            if other != name and other != "none":
                rows.append((f"{other} (shadow)", other, v["episodes"]))
    return rows


def runs_figure(results: Mapping, title: str):
    """The figure of one or more runs of the same maneuver ({algorithm: RunResult}); returns it
    (the caller saves and closes it)."""
    plt = _plt()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    names = list(results)
    rows = _episodes_rows(results)
    style = Style(names + [a for _, a, _ in rows])
    heights = [1.0, 1.5, 1.0, 1.0, 1.4, 0.25 + 0.22 * max(1, len(rows))]
    fig, axes = plt.subplots(len(heights), 1, figsize=(11, 17), sharex=True,
                             gridspec_kw={"height_ratios": heights})
    ax_sw, ax_r, ax_b, ax_f, ax_p, ax_i = axes
    for ax, label in zip(axes, ("steering", "yaw_rate", "sideslip", "lateral_force", "pressure", "interventions")):
        ax.set_label(label)
    t_end = 0.0
    fm_first = None
    for name, r in results.items():
        tr, gw = r.truth, r.gateway
        c, ls = style.color[name], style.style[name]
        t_end = max(t_end, float(tr["t"][-1]))
        ax_sw.plot(tr["t"], np.degrees(tr["steering_wheel_angle"]), color=c, label=name)
        ax_r.plot(tr["t"], np.degrees(tr["yaw_rate"]), color=c, label=name)
        if "yaw_rate_ref" in gw and np.any(np.isfinite(gw["yaw_rate_ref"])):
            ax_r.plot(gw["t"], np.degrees(gw["yaw_rate_ref"]), color=c, ls=":", lw=1.1, label=f"{name} reference",
                      gid=f"reference:{name}")
        ax_b.plot(tr["t"], np.degrees(tr["sideslip"]), color=c, label=name, gid=f"sideslip:{name}")
        ax_f.plot(tr["t"], (tr["lateral_force_fl"] + tr["lateral_force_fr"]) / 1e3, color=c, label=f"{name} front")
        ax_f.plot(tr["t"], (tr["lateral_force_rl"] + tr["lateral_force_rr"]) / 1e3, color=c, ls="--",
                  label=f"{name} rear")
        if name != "none":
            for w in WHEELS:
                ax_p.plot(tr["t"], tr[f"wheel_pressure_{w}_bar"], color=WHEEL_COLORS[w], ls=ls, lw=1.2,
                          gid=f"pressure:{name}:{w}")
        for other in r.interventions:      # a shadow's target pressures (it drives no wheel)
            if other != name and f"{other}:target_pressure_fl_bar" in gw:
                for w in WHEELS:
                    ax_p.plot(gw["t"], gw[f"{other}:target_pressure_{w}_bar"], color=WHEEL_COLORS[w],
                              ls=style.style[other], lw=1.0, alpha=0.8, gid=f"pressure:{other} (shadow target):{w}")
        fm = (r.evaluation or {}).get("fmvss126")
        if fm:
            fm_first = fm_first or fm
            for t0, t1, pct, level in yaw_rate_limits(fm, float(tr["t"][-1])):
                ax_r.plot([t0, t1], [level, level], color=c, ls=(0, (4, 2)), lw=1.6,
                          gid=f"limit:{name}:{pct:g}")
            s = -int(fm["initial_steer_direction"])
            ax_r.plot([fm["first_peak_time_s"]], [s * fm["first_peak_yaw_rate_dps"]], "o", mfc="none", color=c, ms=7,
                      gid=f"first_peak:{name}")
            tt = fmvss_times(fm)
            ax_r.plot([tt[T1_LABEL], tt[T2_LABEL]],
                      [s * fm["yaw_rate_1_00_dps"], s * fm["yaw_rate_1_75_dps"]], "x", color=c, ms=8, mew=2,
                      gid=f"measured:{name}")
    if fm_first is not None:
        for (label, col, lsty), t in zip(FMVSS_LINES, fmvss_times(fm_first).values()):
            for ax in axes:
                ax.axvline(t, color=col, ls=lsty, lw=1.0, gid=f"fmvss:{label}")
            ax_sw.annotate(label, (t, 1.0), xycoords=("data", "axes fraction"), xytext=(2, -2),
                           textcoords="offset points", fontsize=7, va="top", color=col, rotation=90)
    # interventions: one row per algorithm (spans of several algorithms overlap in time)
    for k, (label, alg, eps) in enumerate(rows):
        y = len(rows) - 1 - k
        spans = [(ep["start"], ep["end"] - ep["start"]) for ep in eps]
        ax_i.broken_barh(spans, (y - 0.38, 0.76), facecolors=style.color[alg], alpha=0.75, gid=f"episode:{label}")
    ax_i.set_yticks(range(len(rows)), [lab for lab, _, _ in reversed(rows)], fontsize=8)
    ax_i.set_ylim(-0.6, max(1, len(rows)) - 0.4)
    if rows:
        ax_i.legend(handles=[Patch(color=style.color[a], alpha=0.75, label=f"{lab}: {len(e)} intervention{'' if len(e) == 1 else 's'}")
                             for lab, a, e in rows],
                    fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)
    else:
        ax_i.text(0.5, 0.5, "no controller", transform=ax_i.transAxes, ha="center", va="center", fontsize=8)
    _sideslip_scale(ax_b, results)
    # legends
    fmvss_handles = [Line2D([], [], color=col, ls=lsty, lw=1.0, label=label) for label, col, lsty in FMVSS_LINES]
    ax_sw.legend(handles=ax_sw.get_legend_handles_labels()[0] + (fmvss_handles if fm_first else []),
                 fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)
    extra = []
    if fm_first:
        extra = [Line2D([], [], color="k", ls=(0, (4, 2)), lw=1.6,
                        label=f"FMVSS limit: {YRR_LIMIT_1_PCT:g} % / {YRR_LIMIT_2_PCT:g} % of first peak"),
                 Line2D([], [], color="k", marker="o", mfc="none", ls="none", label="first peak (filtered)"),
                 Line2D([], [], color="k", marker="x", mew=2, ls="none", label="at COS+1.0 / +1.75 s (filtered)")]
    ax_r.legend(handles=ax_r.get_legend_handles_labels()[0] + extra, fontsize=7, loc="upper left",
                bbox_to_anchor=(1.02, 1.0), borderaxespad=0)
    for ax in (ax_b, ax_f):
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)
    controlled = [(n, n) for n in names if n != "none"] + [
        (f"{o} (shadow target)", o) for n, r in results.items() for o in r.interventions
        if o != n and f"{o}:target_pressure_fl_bar" in r.gateway]
    ax_p.legend(handles=[Line2D([], [], color=WHEEL_COLORS[w], lw=2, label=w.upper()) for w in WHEELS]
                + [Line2D([], [], color="k", ls=style.style[a], lw=1.2, label=lab) for lab, a in controlled],
                fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0,
                title="wheel (colour), algorithm (line)", title_fontsize=7)
    ax_sw.set_ylabel("steering wheel [deg]")
    ax_r.set_ylabel("yaw rate [deg/s]")
    ax_b.set_ylabel("sideslip [deg]")
    ax_f.set_ylabel("lateral force [kN]\n(wheel frame, axle sum)")
    ax_p.set_ylabel("wheel pressure [bar]")
    ax_i.set_xlabel("time [s]")
    for ax in axes[:-1]:
        ax.grid(True, alpha=0.3)
    ax_i.grid(True, axis="x", alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.985))
    return fig


def _sideslip_scale(ax, results: Mapping) -> None:
    """A spinning run (sideslip to 180 deg) would flatten every other trace: the axis keeps the
    others' range and the spinning run's legend entry says it is off scale, with its maximum."""
    peak = {n: float(np.nanmax(np.abs(np.degrees(r.truth["sideslip"])))) for n, r in results.items()}
    if len(peak) < 2:
        return
    base = max(5.0, sorted(peak.values())[-2])
    off = {n: p for n, p in peak.items() if p > OFF_SCALE * base}
    if not off or len(off) == len(peak):
        return
    lim = 1.3 * max(p for n, p in peak.items() if n not in off)
    ax.set_ylim(-lim, lim)
    for line in ax.get_lines():
        name = line.get_label()
        if name in off:
            line.set_label(f"{name} (off scale: max {off[name]:.0f} deg)")


def save(fig, path) -> object:
    if isinstance(path, (str, Path)):
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, format="png")
    _plt().close(fig)
    return path


def plot_runs(results: Mapping, path, title: str) -> object:
    return save(runs_figure(results, title), path)
