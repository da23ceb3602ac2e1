"""`rcp-gateway report --interactive`: the run plot as a plotly figure (zoom, pan, one hover
that reads every trace at the same instant), inlined with plotly.js in the report's one HTML
file. plotly is the optional extra `interactive` (`pip install 'rcp-gateway[interactive]'`).

The same content as run_plots.runs_figure, from the same evaluation output: FMVSS 126
instants and the 35 % / 20 % limits (run_plots.fmvss_times / yaw_rate_limits), the reference
yaw rate, sideslip, one colour per wheel and one dash per algorithm, one row per algorithm for
the intervention spans.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from rcp_gateway.lockstep.run_plots import (FMVSS_LINES, WHEEL_COLORS, Style, _episodes_rows, fmvss_times,
                                            yaw_rate_limits)
from rcp_gateway.wire.codec import WHEELS

DECIMATE_TO_HZ = 200.0       # the truth is kept per 1 ms tick; 200 Hz is the gateway's rate and a 5x smaller page
DASHES = {"-": "solid", "--": "dash", "-.": "dashdot", ":": "dot"}


def require_plotly():
    try:
        import plotly  # noqa: F401
    except ImportError:
        raise ValueError("--interactive needs plotly: pip install 'rcp-gateway[interactive]' "
                         "(or leave --interactive out for the static report)") from None


def _hex(color) -> str:
    import matplotlib.colors as mc
    return mc.to_hex(color)


def _dash(ls) -> str:
    if isinstance(ls, str):
        return DASHES.get(ls, "solid")
    _, pattern = ls                                   # matplotlib's (offset, (on, off, ...)) in line widths
    return ",".join(f"{2 * v:g}px" for v in pattern)


def _every(t) -> slice:
    t = np.asarray(t)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    return slice(None, None, max(1, int(round(1.0 / (DECIMATE_TO_HZ * dt)))) if dt > 0 else 1)


def runs_plotly(results: Mapping, title: str):
    """A plotly Figure of runs of one maneuver ({algorithm: RunResult})."""
    require_plotly()
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots
    names = list(results)
    rows = _episodes_rows(results)
    style = Style(names + [a for _, a, _ in rows])
    panels = ["steering wheel [deg]", "yaw rate [deg/s]", "sideslip [deg]", "wheel pressure [bar]", "interventions"]
    fig = make_subplots(rows=len(panels), cols=1, shared_xaxes=True, vertical_spacing=0.025,
                        row_heights=[1.0, 1.5, 1.0, 1.4, 0.25 + 0.2 * max(1, len(rows))], subplot_titles=panels)
    fm_first = None
    for name, r in results.items():
        tr, gw = r.truth, r.gateway
        c, dash = _hex(style.color[name]), _dash(style.style[name])
        k = _every(tr["t"])
        t = tr["t"][k]
        line = dict(color=c)
        fig.add_trace(go.Scatter(x=t, y=np.degrees(tr["steering_wheel_angle"][k]), name=name, legendgroup=name,
                                 line=line), row=1, col=1)
        fig.add_trace(go.Scatter(x=t, y=np.degrees(tr["yaw_rate"][k]), name=f"{name} yaw rate", legendgroup=name,
                                 line=line, showlegend=False), row=2, col=1)
        if "yaw_rate_ref" in gw and np.any(np.isfinite(gw["yaw_rate_ref"])):
            fig.add_trace(go.Scatter(x=gw["t"], y=np.degrees(gw["yaw_rate_ref"]), name=f"{name} reference",
                                     legendgroup=name, line=dict(color=c, dash="dot", width=1)), row=2, col=1)
        fig.add_trace(go.Scatter(x=t, y=np.degrees(tr["sideslip"][k]), name=f"{name} sideslip", legendgroup=name,
                                 line=line, showlegend=False), row=3, col=1)
        if name != "none":
            for w in WHEELS:
                fig.add_trace(go.Scatter(x=t, y=tr[f"wheel_pressure_{w}_bar"][k], name=f"{name} {w.upper()}",
                                         legendgroup=name, line=dict(color=_hex(WHEEL_COLORS[w]), dash=dash)),
                              row=4, col=1)
        for other in r.interventions:      # a shadow's target pressures (it drives no wheel)
            if other != name and f"{other}:target_pressure_fl_bar" in gw:
                for w in WHEELS:
                    fig.add_trace(go.Scatter(x=gw["t"], y=gw[f"{other}:target_pressure_{w}_bar"],
                                             name=f"{other} (shadow target) {w.upper()}", legendgroup=other,
                                             line=dict(color=_hex(WHEEL_COLORS[w]), dash=_dash(style.style[other]),
                                                       width=1)), row=4, col=1)
        fm = (r.evaluation or {}).get("fmvss126")
        if fm:
            fm_first = fm_first or fm
            s = -int(fm["initial_steer_direction"])
            tt = list(fmvss_times(fm).values())
            fig.add_trace(go.Scatter(x=[fm["first_peak_time_s"], tt[2], tt[3]],
                                     y=[s * fm["first_peak_yaw_rate_dps"], s * fm["yaw_rate_1_00_dps"],
                                        s * fm["yaw_rate_1_75_dps"]],
                                     name=f"{name} first peak, at COS+1.0 / +1.75 s (filtered)", legendgroup=name,
                                     mode="markers", marker=dict(color=c, symbol=["circle-open", "x", "x"], size=9)),
                          row=2, col=1)
            for t0, t1, pct, level in yaw_rate_limits(fm, float(tr["t"][-1])):
                fig.add_trace(go.Scatter(x=[t0, t1], y=[level, level], name=f"{name} FMVSS limit {pct:g} %",
                                         legendgroup=name, mode="lines", line=dict(color=c, dash="dash", width=2)),
                              row=2, col=1)
    if fm_first is not None:
        for (label, col, _), x in zip(FMVSS_LINES, fmvss_times(fm_first).values()):
            for row in range(1, len(panels) + 1):
                fig.add_vline(x=x, line=dict(color=_hex(col), width=1, dash="dot"), row=row, col=1)
            fig.add_annotation(x=x, y=1.0, yref="y domain", text=label, showarrow=False, textangle=-90,
                               xanchor="left", yanchor="top", font=dict(size=9, color=_hex(col)), row=1, col=1)
    for k, (label, alg, eps) in enumerate(rows):
        y = len(rows) - 1 - k
        xs, ys = [], []
        for ep in eps:
            xs += [ep["start"], ep["end"], None]
            ys += [y, y, None]
        fig.add_trace(go.Scatter(x=xs, y=ys, mode="lines", name=f"{label}: {len(eps)} interventions",
                                 line=dict(color=_hex(style.color[alg]), width=14), opacity=0.75,
                                 connectgaps=False), row=len(panels), col=1)
    fig.update_yaxes(tickvals=list(range(len(rows))), ticktext=[lab for lab, _, _ in reversed(rows)],
                     range=[-0.6, max(1, len(rows)) - 0.4], row=len(panels), col=1)
    fig.update_xaxes(title_text="time [s]", row=len(panels), col=1)
    fig.update_layout(title=dict(text=title, font=dict(size=13)), height=1500, hovermode="x unified",
                      template="plotly_white", legend=dict(font=dict(size=10)))
    return fig


def runs_html(results: Mapping, title: str, include_plotlyjs: bool = True) -> str:
    """The figure as an HTML fragment; plotly.js inlined (include_plotlyjs) once per page."""
    return runs_plotly(results, title).to_html(full_html=False, include_plotlyjs=include_plotlyjs,
                                               config={"displaylogo": False})
