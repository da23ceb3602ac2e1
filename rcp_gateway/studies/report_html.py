"""`rcp-gateway report FILE.json`: one self-contained HTML file (tables, and the plots
inlined as base64 PNG) for every JSON the tool writes: `simulate`, `demo`, `compare` (also
`run --listen-only`), `sweep`, `study delay`, `worst-case` with their own pages and plots;
`bus-budget`, `replay`, `map-check`, `run`, a recording's sidecar, `study equal-brake`,
`study claims`, `study allocation`, `sim-plant run` and `sim-plant characterize` as readable
tables of what they hold (numbers rounded, units from the keys' names, never a raw dict).

Plots of time histories re-run the closed loop from the inputs recorded in the JSON
(every run is deterministic), so the JSON files stay small.
"""
from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

from rcp_gateway.evaluation.metrics import LAT_DISP_LIMIT_M, YRR_LIMIT_1_PCT, YRR_LIMIT_2_PCT
from rcp_gateway.evaluation.text import describe_params, number, readable, split_unit
from rcp_gateway.runtime.coverage import COVERED_THRESHOLD, format_count
from rcp_gateway.studies import plots


WHAT = "not the JSON of an rcp-gateway or sim-plant command"

# (kind, title, test) in the order they are tried; the first that matches names the JSON
KINDS = (
    ("delay", "study delay: added sensor delays", lambda d: d.get("study") == "delay"),
    ("worst-case", "worst-case steering input", lambda d: d.get("study") == "worst-case"),
    ("sweep", "sweep", lambda d: "rows" in d and "varied" in d),
    ("run", "simulate: one closed-loop run", lambda d: "fmvss126" in d and "algorithm" in d and "maneuver" in d),
    ("demo", "demo: Sine with Dwell, every algorithm", lambda d: bool(d) and all(
        isinstance(v, dict) and "amplitude" in v and any(isinstance(x, dict) and "fmvss126" in x for x in v.values())
        for v in d.values())),
    ("compare", "compare: algorithms in shadow mode on logs", lambda d: "logs" in d and "totals" in d),
    ("map-check", "map-check: what a signal map makes of a log", lambda d: "logs" in d and "map" in d),
    ("sidecar", "recording sidecar", lambda d: "frames_by_id" in d and "verification" in d),
    ("bus-budget", "bus-budget: bus load of the DBC's frames", lambda d: {"bitrate", "load", "frames"} <= set(d)),
    ("replay", "replay: a log put on a bus", lambda d: "pacing_p50_ms" in d or {"log", "frames_sent"} <= set(d)),
    ("plant-run", "sim-plant run", lambda d: "max_pressure_after_command_loss_bar" in d),
    ("live-run", "run: the gateway in real time", lambda d: "realtime" in d and "interventions" in d),
    ("equal-brake", "study equal-brake", lambda d: {"reference", "scaled", "gain"} <= set(d)),
    ("claims", "study claims", lambda d: {"amplitudes", "roads", "shares"} <= set(d)),
    ("allocation", "study allocation", lambda d: {"best_fixed", "dynamic", "paper"} <= set(d)),
    ("characterize", "sim-plant characterize: the plant's handling figures",
     lambda d: "delta_0p3g_deg" in d and "vehicle" in d),
)


def kind_of(data: dict) -> str:
    if not isinstance(data, dict):
        raise ValueError(f"{WHAT} (a {type(data).__name__}, not an object)")
    for kind, _, test in KINDS:
        try:
            if test(data):
                return kind
        except (TypeError, AttributeError):
            continue
    raise ValueError(f"{WHAT} (no known keys: {', '.join(sorted(map(str, data))[:8]) or 'an empty object'})")


def _png(fn, data, **kw) -> str:
    buf = io.BytesIO()
    fn(data, buf, **kw)
    return ('<img alt="plot" style="max-width:100%" src="data:image/png;base64,'
            + base64.b64encode(buf.getvalue()).decode("ascii") + '">')


def _cell(v, key: str = "") -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        if key in ("pass", "passed", "ok") or key.startswith("pass_"):
            return "pass" if v else "<b>FAIL</b>"
        return "yes" if v else "no"
    if isinstance(v, float) and key in ("coverage", "load", "load_limit"):
        return f"{100.0 * v:.1f} %"
    return html.escape(readable(v))


KEY_LABELS = {"yaw_rate_ratio_1_00": "yaw rate ratio at COS+1.0 s [%]",
              "yaw_rate_ratio_1_75": "yaw rate ratio at COS+1.75 s [%]",
              "yaw_rate_1_00_dps": "yaw rate at COS+1.0 s [deg/s]", "yaw_rate_1_75_dps": "yaw rate at COS+1.75 s [deg/s]",
              "pass_yaw_rate_1_00": "pass at COS+1.0 s", "pass_yaw_rate_1_75": "pass at COS+1.75 s"}


def _label(key: str) -> str:
    if key in KEY_LABELS:
        return KEY_LABELS[key]
    name, unit = split_unit(str(key))
    return f"{name} [{unit}]" if unit else name


def _table(rows: list[dict], keys: list[str], labels: list[str] | None = None) -> str:
    labels = labels or [_label(k) for k in keys]
    head = "".join(f"<th>{html.escape(l)}</th>" for l in labels)
    body = "".join("<tr>" + "".join(f"<td>{_cell(r.get(k), k)}</td>" for k in keys) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _kv(pairs) -> str:
    """A two-column table: (label, value[, key]) -> label | rounded value."""
    body = "".join(f"<tr><th>{html.escape(p[0])}</th><td>{p[1] if len(p) > 2 and p[2] is None else _cell(p[1], p[2] if len(p) > 2 else '')}</td></tr>"
                   for p in pairs)
    return f"<table class='kv'>{body}</table>"


MAX_ROWS = 200


def _generic(d: dict, depth: int = 0) -> str:
    """Any JSON object as tables: its numbers and words, then each block under its own heading,
    lists of objects as tables (at most MAX_ROWS rows, the rest counted)."""
    parts = []
    if {"count", "status", "coverage"} <= set(d) and d.get("status"):   # a count is clean only when covered
        d = {**d, "count": format_count(d["count"], {"coverage": d["coverage"], "status": d["status"],
                                                     "threshold": COVERED_THRESHOLD})}
    scalars = [(_label(k), v, k) for k, v in d.items() if not isinstance(v, (dict, list))]
    scalars += [(_label(k), v, k) for k, v in d.items()
                if isinstance(v, list) and not any(isinstance(x, (dict, list)) for x in v)]
    if scalars:
        parts.append(_kv(scalars))
    h = f"h{min(3 + depth, 6)}"
    for k, v in d.items():
        if isinstance(v, dict) and v:
            if depth >= 3:
                parts.append(f"<p><b>{html.escape(_label(k))}</b>: {html.escape(readable(v))}</p>")
            else:
                parts.append(f"<{h}>{html.escape(_label(k))}</{h}>" + _generic(v, depth + 1))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            keys = list(dict.fromkeys(kk for x in v for kk in x))
            more = f"<p>... {len(v) - MAX_ROWS} more rows</p>" if len(v) > MAX_ROWS else ""
            parts.append(f"<{h}>{html.escape(_label(k))} ({len(v)})</{h}>" + _table(v[:MAX_ROWS], keys) + more)
        elif isinstance(v, list) and v:
            parts.append(f"<{h}>{html.escape(_label(k))} ({len(v)})</{h}><p>"
                         + html.escape("; ".join(readable(x) for x in v[:MAX_ROWS])) + "</p>")
    return "".join(parts)


RESULT_KEYS = ["pass", "yaw_rate_ratio_1_00", "yaw_rate_ratio_1_75", "lateral_displacement_m", "interventions",
               "path_departure_m", "yaw_angle_deg", "sideslip_max_deg", "roll_max_deg", "yaw_rate_rmse_dps",
               "brake_input_bar_s"]
RESULT_LABELS = ["FMVSS 126", "YRR@1.0 s [%]", "YRR@1.75 s [%]", "lat. disp. [m]", "interventions", "path dep. [m]",
                 "yaw angle [deg]", "max sideslip [deg]", "max roll [deg]", "yaw-rate err RMS [deg/s]",
                 "brake [bar s]"]


def _pct(v) -> str:
    return "-" if v is None else f"{number(100.0 * v, '.1f')} %"


def _run_rows(d: dict) -> list[tuple]:
    """(quantity, value, key) of one run's JSON, rounded, a count with its coverage."""
    fm = d.get("fmvss126") or {}
    ev = d.get("evaluation") or {}
    sae = ev.get("sae_criteria") or {}
    cov = ({"coverage": d["coverage"], "status": d["status"], "threshold": COVERED_THRESHOLD}
           if d.get("status") else None)    # a count is clean only when covered (runtime.coverage)
    counts = d.get("intervention_counts") or {}
    rows = []
    if fm:
        rows += [("FMVSS 126 verdict", fm.get("pass"), "pass"),
                 (f"yaw rate ratio at COS+1.0 s [%] (limit < {YRR_LIMIT_1_PCT:g})", fm.get("yaw_rate_ratio_1_00"), ""),
                 (f"yaw rate ratio at COS+1.75 s [%] (limit < {YRR_LIMIT_2_PCT:g})", fm.get("yaw_rate_ratio_1_75"), ""),
                 (f"lateral displacement at BOS+1.07 s [m] (limit >= {LAT_DISP_LIMIT_M:g})",
                  fm.get("lateral_displacement_m"), ""),
                 ("first yaw-rate peak [deg/s] (filtered)", fm.get("first_peak_yaw_rate_dps"), ""),
                 ("BOS / COS [s]", f"{number(fm['bos_s'], '.3f')} / {number(fm['cos_s'], '.3f')}"
                  if "bos_s" in fm and "cos_s" in fm else "-", None)]
    rows += [("ESC interventions (episodes)", html.escape(format_count(d["interventions"], cov)), None),
             ("controller activations", counts.get("activations"), ""),
             ("pressure build-up/release cycles (4 wheels)", counts.get("pressure_cycles"), ""),
             ("coverage (cycles the algorithm could act)", _pct(d.get("coverage")) + f" ({d.get('status') or '-'})",
              None),
             ("peak yaw rate, first half sine [deg/s]", d.get("peak_yaw_rate_dps"), ""),
             ("path departure [m]", d.get("path_departure_m"), ""),
             ("yaw angle [deg]", d.get("yaw_angle_deg"), ""),
             ("yaw-rate error to the reference, RMS after BOS [deg/s]", sae.get("yaw_rate_rmse_dps"), ""),
             ("sideslip RMS after BOS [deg]", sae.get("sideslip_rms_deg"), ""),
             ("speed loss [km/h]", sae.get("speed_loss_kmh"), ""),
             ("total brake input [bar s]", (ev.get("brake_input") or {}).get("total_bar_s"), "")]
    return rows


def _episodes_table(named: dict) -> str:
    rows = [{"algorithm": n, "start_s": e["start"], "end_s": e["end"], "duration_s": e["duration"],
             "wheels": ", ".join(w.upper() for w in e.get("wheels", [])), "peak_pressure_bar": e.get("peak_pressure_bar")}
            for n, eps in named.items() for e in eps]
    if not rows:
        return "<p>no interventions</p>"
    return _table(rows, ["algorithm", "start_s", "end_s", "duration_s", "wheels", "peak_pressure_bar"])


class _Interactive:
    """--interactive: time histories as plotly figures; plotly.js inlined once per page."""

    def __init__(self):
        self.js_included = False

    def figure(self, results: dict, title: str) -> str:
        from rcp_gateway.lockstep.run_plots_interactive import runs_html
        out = runs_html(results, title, include_plotlyjs=not self.js_included)
        self.js_included = True
        return out


def _run_page(data: dict, interactive: _Interactive | None = None) -> list[str]:
    from rcp_gateway.lockstep.run_plots import run_title
    parts = [f"<p>{html.escape(run_title(data['maneuver'], data.get('maneuver_params'), data.get('seed', 0), data.get('vehicle'), vehicle_recorded='vehicle' in data, inputs=data))}; "
             f"algorithm <b>{html.escape(data['algorithm'])}</b>"
             + (f", shadows {html.escape(', '.join(data['shadows']))}" if data.get("shadows") else "") + "</p>"]
    parts.append(_kv(_run_rows(data)))
    sh = data.get("shadow_interventions") or {}
    if sh:
        rows = [{"shadow": n, "interventions": html.escape(format_count(v["count"], {"coverage": v.get("coverage"),
                 "status": v.get("status"), "threshold": COVERED_THRESHOLD} if v.get("status") else None)),
                 "activations": (v.get("counts") or {}).get("activations"),
                 "pressure cycles": (v.get("counts") or {}).get("pressure_cycles"),
                 "coverage": _pct(v.get("coverage")), "status": v.get("status")} for n, v in sh.items()]
        parts.append("<h2>shadow algorithms</h2>" + _table(rows, list(rows[0])))
    parts.append("<h2>interventions</h2>" + _episodes_table(
        {data["algorithm"]: data.get("intervention_episodes") or [],
         **{f"{n} (shadow)": v.get("episodes") or [] for n, v in sh.items()}}))
    if interactive is not None:
        title = run_title(data["maneuver"], data.get("maneuver_params"), data.get("seed", 0), data.get("vehicle"),
                          vehicle_recorded="vehicle" in data, inputs=data) + "; re-run of the JSON's inputs"
        parts.append("<h2>time histories</h2>" + interactive.figure({data["algorithm"]: plots.rerun(data)}, title))
    else:
        parts.append("<h2>time histories</h2>" + _png(plots.plot_run, data))
    return parts


def _demo_page(data: dict, interactive: _Interactive | None = None) -> list[str]:
    from types import SimpleNamespace
    from rcp_gateway.lockstep.report import _rows, thesis_value
    from rcp_gateway.evaluation.thesis import THESIS_RESULTS
    from rcp_gateway.lockstep.run_plots import runs_figure, run_title
    from sim_plant.maneuver_args import describe_amplitude
    parts = []
    for label, block in data.items():
        from rcp_gateway.algorithms.registry import ALGORITHMS     # demo.json's keys are sorted: the registry's order
        order = [n for n in ALGORITHMS if n in block] + sorted(n for n in block if n not in ALGORITHMS)
        runs = {n: block[n] for n in order if n != "amplitude"}
        amp = block["amplitude"]
        first = next(iter(runs.values()))
        # the runs' recorded vehicle (demo runs one vehicle); a demo.json written before simulate
        # recorded it: the default, and the title says it is assumed
        title = run_title("sine-with-dwell", {"amplitude_deg": amp["amplitude_deg"]}, first.get("seed", 0),
                          first.get("vehicle"), vehicle_recorded="vehicle" in first, inputs=first)
        parts.append(f"<h2>Sine with Dwell {html.escape(describe_amplitude(amp))}</h2><p>"
                     + html.escape(title) + "</p>")
        per = {n: _rows(SimpleNamespace(to_dict=lambda r=r: r)) for n, r in runs.items()}
        head = "<tr><th>quantity</th>" + "".join(f"<th>{html.escape(n)}</th><th>thesis</th>" for n in runs) + "</tr>"
        body = ""
        for i, (q, _) in enumerate(per[next(iter(runs))]):
            body += f"<tr><th>{html.escape(q)}</th>" + "".join(
                f"<td>{_cell(per[n][i][1], 'pass' if 'verdict' in q else '')}</td>"
                f"<td>{_cell(thesis_value(THESIS_RESULTS, q, n), 'pass' if 'verdict' in q else '')}</td>"
                for n in runs) + "</tr>"
        parts.append(f"<table>{head}{body}</table>")
        parts.append("<h3>interventions</h3>" + _episodes_table(
            {n: r.get("intervention_episodes") or [] for n, r in runs.items() if n != "none"}))
        try:
            from rcp_gateway.lockstep.simulate import rerun
            results = {n: rerun(r) for n, r in runs.items()}    # each run's recorded inputs
        except ValueError as err:      # an algorithm this install does not have (a plugin)
            parts.append(f"<p>no plot: {html.escape(str(err))}</p>")
            continue
        title += "; re-run of the JSON's inputs"
        if interactive is not None:
            parts.append(interactive.figure(results, title))
        else:
            parts.append(_png(lambda _d, buf: plots._save(runs_figure(results, title), buf), None))
    return parts


def _compare_page(data: dict) -> list[str]:
    algs = data.get("algorithms") or []
    logs = data.get("logs") or []
    parts = [f"<p>{len(logs)} log{'' if len(logs) == 1 else 's'}"
             + (f", {len(data['failed'])} failed" if data.get("failed") else "")
             + f"; algorithms {html.escape(', '.join(algs))}; source {html.escape(str(data.get('source', '-')))}; "
             f"{readable(data.get('rate_hz'))} Hz schedule. A count is clean only on a covered log "
             f"(>= {100 * COVERED_THRESHOLD:g} % of cycles with every input fresh and plausible).</p>"]
    rows = []
    for a in algs:
        t = (data.get("totals") or {}).get(a) or {}
        rows.append({"algorithm": a, "interventions (covered logs)": (data.get("total") or {}).get(a),
                     "covered logs": (t.get("covered") or {}).get("logs"),
                     "partial logs": (t.get("partial") or {}).get("logs"),
                     "uncovered logs": (t.get("uncovered") or {}).get("logs"),
                     "not applicable logs": (t.get("not applicable") or {}).get("logs"),
                     "coverage": _pct(t.get("coverage"))})
    parts.append("<h2>totals</h2>" + _table(rows, list(rows[0])) if rows else "")
    rows = []
    for log in logs:
        row = {"log": Path(str(log.get("path", "-"))).name, "duration_s": log.get("duration_s"),
               "frames": log.get("frames")}
        fm = (log.get("evaluation") or {}).get("fmvss126")
        row["FMVSS 126"] = ("pass" if fm["pass"] else "FAIL") + (
            f" (YRR {number(fm['yaw_rate_ratio_1_00'], '.1f')} % / {number(fm['yaw_rate_ratio_1_75'], '.1f')} %)") \
            if fm else "no SwD in the log"
        for a in algs:
            r = (log.get("algorithms") or {}).get(a) or {}
            if r.get("applicable") is False:
                row[a] = "not applicable"
                continue
            cov = {"coverage": r.get("coverage"), "status": r.get("status"), "threshold": COVERED_THRESHOLD}
            row[a] = format_count(r.get("interventions"), cov if r.get("status") else None) + (
                "" if r.get("status") != "covered" else f" (coverage {_pct(r.get('coverage'))})")
        rows.append(row)
    if rows:
        parts.append("<h2>per log</h2>" + _table(rows, list(rows[0])))
        if any(r.get("episodes") for log in logs for r in (log.get("algorithms") or {}).values()):
            parts.append("<h2>interventions over time</h2>" + _png(plots.plot_compare_timeline, data))
        else:
            parts.append("<p>no algorithm intervened in any log (no timeline to draw)</p>")
    if data.get("failed"):
        parts.append("<h2>logs that could not be compared</h2>" + _generic({"failed": data["failed"]}))
    return parts


def render(data: dict, title: str = "", interactive: bool = False) -> str:
    """The page; interactive: the time histories of `simulate` and `demo` JSON as plotly figures
    (the extra `interactive`); the other plots stay PNG (heat maps and bars gain nothing by it)."""
    kind = kind_of(data)
    inter = None
    if interactive:
        from rcp_gateway.lockstep.run_plots_interactive import require_plotly
        require_plotly()
        inter = _Interactive()
    heading = dict((k, t) for k, t, _ in KINDS)[kind]
    parts = [f"<h1>{html.escape(title or 'rcp-gateway ' + kind)}</h1><p class='kind'>{html.escape(heading)}</p>"]
    if kind == "sweep":
        ex = data["execution"]
        parts.append(f"<p>{html.escape(str(data.get('source', '')))}: {len(data['points'])} points x "
                     f"{len(data['algorithms'])} algorithms, mode {html.escape(str(data['mode']))}, maneuver "
                     f"{html.escape(str(data['maneuver']))}; {ex['runs']} runs in {ex['wall_s']:.1f} s "
                     f"({html.escape(str(ex['executor']))}).</p>")
        keys = ["point", "algorithm", *data["varied"], *RESULT_KEYS, "error"]
        parts.append(_table(data["rows"], keys, ["point", "algorithm", *map(_label, data["varied"]), *RESULT_LABELS,
                                                 "error"]))
        for value in ("sideslip_max_deg", "yaw_rate_ratio_1_00", "interventions"):
            parts.append(f"<h2>heat map: {html.escape(_label(value))}</h2>"
                         + _png(plots.plot_sweep_heatmap, data, value=value))
    elif kind == "delay":
        parts.append(f"<p>Sine with Dwell {data['amplitude_deg']:g} deg, seed {data['seed']}; added delays "
                     f"{', '.join(f'{d:g}' for d in data['delays_ms'])} ms; thesis: "
                     f"{html.escape(data['thesis']['text'])}</p>")
        parts.append(_table(data["rows"], ["case", "delay_ms", "algorithm", *RESULT_KEYS],
                            ["case", "delay [ms]", "algorithm", *RESULT_LABELS]))
        parts.append(_png(plots.plot_delay, data))
    elif kind == "worst-case":
        for a, s in data["searches"].items():
            inp = s["best"]["input"]
            parts.append(f"<h2>worst case for {html.escape(a)}</h2><p>cost {s['best']['cost']:.3f} "
                         f"(SwD {s['swd']['cost']:.3f}) after {s['evaluations']} runs; input "
                         + html.escape(describe_params(inp)) + "</p>")
            rows = [{"run": f"SwD, {a}", **s["swd"]}] + [{"run": f"worst, {b}", **r}
                                                          for b, r in data["cross"][a].items()]
            parts.append(_table(rows, ["run", "cost", *RESULT_KEYS], ["run", "cost", *RESULT_LABELS]))
        th = data["thesis"]
        parts.append("<h2>thesis Tables 5.1-5.3</h2>" + _generic({k: th[k] for k in ("yaw-rate", "lateral-force")
                                                                  if k in th}, 1))
        parts.append(_png(plots.plot_worst_case, data))
        parts.append(_png(plots.plot_worst_case_history, data))
    elif kind == "run":
        parts += _run_page(data, inter)
    elif kind == "demo":
        parts += _demo_page(data, inter)
    elif kind == "compare":
        parts += _compare_page(data)
    else:
        parts.append(_generic(data))
    style = ("body{font-family:sans-serif;margin:2em;max-width:1400px} table{border-collapse:collapse;"
             "font-size:12px;margin:0.5em 0} td,th{border:1px solid #bbb;padding:2px 6px;text-align:right} "
             "th{background:#eee} table.kv th,tr>th:first-child{text-align:left} p.kind{color:#555}")
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title or kind)}</title>"
            f"<style>{style}</style></head><body>{''.join(parts)}</body></html>\n")


def write_report(json_path: Path, html_path: Path | None = None, interactive: bool = False) -> Path:
    p = Path(json_path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise ValueError(f"no such file: {p}") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{p}: not JSON: {e}") from None
    out = Path(html_path) if html_path else p.with_suffix(".html")
    try:
        page = render(data, title=f"rcp-gateway report: {p.name}", interactive=interactive)
    except (KeyError, TypeError, AttributeError, IndexError) as err:   # a field missing or of the wrong type
        raise ValueError(f"{p}: {kind_of(data)} JSON with a missing or wrongly typed field "
                         f"({type(err).__name__}: {err})") from None
    out.write_text(page)
    return out
