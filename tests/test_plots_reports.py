"""The run plots (demo.png, the report's run plot) and `rcp-gateway report` on every JSON the
tool writes: what the figures hold (matplotlib objects, not pixels) and what the pages say.

FMVSS 126 instants and limits are checked against `metrics.fmvss126` called here on the run's
truth; counts and episodes against the run's own interventions.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from rcp_gateway.cli import main as cli
from rcp_gateway.evaluation import metrics
from rcp_gateway.evaluation.text import describe_params, readable
from rcp_gateway.lockstep.run_plots import WHEEL_COLORS, runs_figure, run_title
from rcp_gateway.lockstep.simulate import simulate
from rcp_gateway.studies import report_html
from rcp_gateway.wire.codec import WHEELS

GOLDEN = Path(__file__).resolve().parent / "golden"
AMP = {"amplitude_deg": 270.0}


@pytest.fixture(scope="module")
def runs():
    return {n: simulate("sine-with-dwell", n, seed=0, maneuver_params=AMP) for n in ("none", "yaw-rate", "lateral-force")}


@pytest.fixture(scope="module")
def figure(runs):
    import matplotlib.pyplot as plt
    fig = runs_figure(runs, run_title("sine-with-dwell", AMP, 0, "suv-thesis"))
    yield fig
    plt.close(fig)


def _axes(fig):
    return {ax.get_label(): ax for ax in fig.axes}


def _gid(ax, gid):
    return [a for a in ax.get_children() if a.get_gid() == gid]


def test_the_run_plot_has_every_panel_and_the_run_in_its_title(figure):
    assert {"steering", "yaw_rate", "sideslip", "lateral_force", "pressure", "interventions"} <= set(_axes(figure))
    title = figure._suptitle.get_text()
    for part in ("Sine with Dwell", "amplitude 270 deg", "80 km/h", "mu 1", "seed 0", "vehicle suv-thesis"):
        assert part in title, (part, title)


def test_sideslip_panel_shows_each_runs_sideslip(figure, runs):
    ax = _axes(figure)["sideslip"]
    for n, r in runs.items():
        (line,) = _gid(ax, f"sideslip:{n}")
        np.testing.assert_allclose(line.get_ydata(), np.degrees(r.truth["sideslip"]))
    # the spinning uncontrolled run is off scale, and its legend says so
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(lab.startswith("none (off scale: max") for lab in labels), labels
    assert ax.get_ylim()[1] < 30.0


def test_fmvss_instants_and_limits_are_metrics_fmvss126s(figure, runs):
    axes = _axes(figure)
    tr = runs["none"].truth
    fm = metrics.fmvss126(tr["t"], tr["steering_wheel_angle"], tr["yaw_rate"], tr["lateral_accel"])
    want = {"BOS": fm.bos_s, "COS": fm.cos_s, "COS+1.0 s": fm.cos_s + 1.0, "COS+1.75 s": fm.cos_s + 1.75}
    for label, t in want.items():
        for ax in axes.values():                      # on every panel
            (line,) = _gid(ax, f"fmvss:{label}")
            assert line.get_xdata()[0] == pytest.approx(t, abs=1e-9)
    legend = [t.get_text() for t in axes["steering"].get_legend().get_texts()]
    assert {"BOS", "COS", "COS+1.0 s", "COS+1.75 s"} <= set(legend)
    for n, r in runs.items():
        tr = r.truth
        fm = metrics.fmvss126(tr["t"], tr["steering_wheel_angle"], tr["yaw_rate"], tr["lateral_accel"])
        peak = fm.first_peak_yaw_rate / metrics.DEG * -fm.initial_steer_direction   # reversal direction, plot sign
        (l35,) = _gid(axes["yaw_rate"], f"limit:{n}:35")
        (l20,) = _gid(axes["yaw_rate"], f"limit:{n}:20")
        np.testing.assert_allclose(l35.get_xdata(), [fm.cos_s + 1.0, fm.cos_s + 1.75])
        np.testing.assert_allclose(l35.get_ydata(), [0.35 * peak] * 2)
        assert l20.get_xdata()[0] == pytest.approx(fm.cos_s + 1.75)
        np.testing.assert_allclose(l20.get_ydata(), [0.20 * peak] * 2)
        (m,) = _gid(axes["yaw_rate"], f"measured:{n}")   # the yaw rates the ratios were computed from
        np.testing.assert_allclose(m.get_ydata(), np.array([fm.yaw_rate_1_00, fm.yaw_rate_1_75])
                                   / metrics.DEG * -fm.initial_steer_direction)
    # a controller's reference yaw rate is drawn
    assert _gid(axes["yaw_rate"], "reference:yaw-rate")


def test_interventions_one_row_and_one_legend_entry_per_algorithm(figure, runs):
    ax = _axes(figure)["interventions"]
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert len(legend) == 2                            # none never intervenes: no row
    for n in ("yaw-rate", "lateral-force"):
        eps = runs[n].interventions[n]["episodes"]
        assert f"{n}: {len(eps)} interventions" in legend
        (bars,) = _gid(ax, f"episode:{n}")
        spans = sorted((float(p.vertices[:, 0].min()), float(p.vertices[:, 0].max())) for p in bars.get_paths())
        assert len(eps) > 0
        np.testing.assert_allclose(spans, sorted((e["start"], e["end"]) for e in eps))
    ticks = [t.get_text() for t in ax.get_yticklabels()]
    assert sorted(ticks) == ["lateral-force", "yaw-rate"]
    # the rows do not overlap: each algorithm's bars sit in their own band
    y = {n: _gid(ax, f"episode:{n}")[0].get_paths()[0].vertices[:, 1] for n in ("yaw-rate", "lateral-force")}
    assert max(y["lateral-force"]) < min(y["yaw-rate"]) or max(y["yaw-rate"]) < min(y["lateral-force"])


def test_pressures_one_colour_per_wheel_one_line_style_per_algorithm(figure):
    import matplotlib.colors as mc
    ax = _axes(figure)["pressure"]
    colours, styles = {}, {}
    for n in ("yaw-rate", "lateral-force"):
        for w in WHEELS:
            (line,) = _gid(ax, f"pressure:{n}:{w}")
            colours.setdefault(w, set()).add(mc.to_hex(line.get_color()))
            styles.setdefault(n, set()).add(str(line.get_linestyle()))
    assert all(len(c) == 1 for c in colours.values())          # a wheel keeps its colour across algorithms
    assert len({next(iter(c)) for c in colours.values()}) == 4   # four distinct wheel colours
    assert {w: next(iter(c)) for w, c in colours.items()} == {w: mc.to_hex(c) for w, c in WHEEL_COLORS.items()}
    assert all(len(s) == 1 for s in styles.values()) and styles["yaw-rate"] != styles["lateral-force"]
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend[:4] == ["FL", "FR", "RL", "RR"] and {"yaw-rate", "lateral-force"} <= set(legend)


def test_title_reads_the_maneuvers_parameters():
    t = run_title("sine-with-dwell", {"amplitude_deg": 150.0, "speed_kph": 60.0, "mu": 0.3}, 7, "suv-thesis")
    assert "amplitude 150 deg" in t and "60 km/h" in t and "mu 0.3" in t and "seed 7" in t
    t = run_title("sine-with-dwell", {"amplitude_deg": 150.0, "mu_left": 1.0, "mu_right": 0.3}, 0, None,
                  vehicle_recorded=False)
    assert "split mu 1 left / 0.3 right" in t and "(assumed: not in the JSON)" in t
    assert describe_params({"amplitude_deg": 270.0}) == "amplitude 270 deg"
    assert readable(-0.0001) == "-0.0001" and readable(-0.0) == "0" and readable(0.52363941) == "0.524"


# --------------------------------------------------------------------------- report

@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    """The JSONs of the commands that are cheap to run here (real outputs, through the CLI)."""
    d = tmp_path_factory.mktemp("outputs")
    log = d / "swd.log"
    assert cli.main(["simulate", "--algorithm", "yaw-rate", "--shadow", "lateral-force", "--record", str(log),
                     "--json", str(d / "simulate.json")]) == 0
    assert cli.main(["compare", str(log), "--json", str(d / "compare.json")]) == 0
    assert cli.main(["bus-budget", "--json", str(d / "budget.json")]) == 0
    assert cli.main(["replay", str(log), "--interface", "virtual", "--channel", "rcp-report-test", "--speed", "50",
                     "--json", str(d / "replay.json")]) == 0
    return d


def _page(path: Path, tmp_path: Path) -> str:
    out = tmp_path / (path.stem + ".html")
    assert cli.main(["report", str(path), "--html", str(out)]) == 0
    return out.read_text()


def _text(page: str) -> str:
    """The page without its style sheet and images (what a reader sees)."""
    page = re.sub(r"<style>.*?</style>", "", page, flags=re.S)
    return re.sub(r'src="data:image/png;base64,[^"]*"', "", page)


def _no_raw_dict(page: str) -> None:
    text = _text(page)
    assert not re.search(r"\{\s*(&quot;|&#x27;|\"|')", text), re.search(r".{40}\{\s*(&quot;|&#x27;|\"|').{40}", text)
    assert "amplitude_deg" not in text


def test_report_of_a_simulate_run(outputs, tmp_path):
    data = json.loads((outputs / "simulate.json").read_text())
    page = _page(outputs / "simulate.json", tmp_path)
    _no_raw_dict(page)
    text = _text(page)
    fm = data["fmvss126"]
    assert "amplitude 270 deg, 80 km/h" in text and "seed 0" in text
    assert f"<td>{readable(fm['yaw_rate_ratio_1_00'])}</td>" in text
    assert f"<td>{readable(fm['lateral_displacement_m'])}</td>" in text
    assert f"<td>{readable(data['path_departure_m'])}</td>" in text
    assert repr(fm["yaw_rate_ratio_1_00"]) not in text            # never the unrounded float
    assert "lateral-force (shadow)" in text
    for e in data["intervention_episodes"]:
        assert f"<td>{readable(e['start'])}</td>" in text
    assert page.count("data:image/png;base64,") == 1


def test_report_of_demo_json(runs, tmp_path):
    demo = {"270": {"amplitude": AMP, **{n: r.to_dict() for n, r in sorted(runs.items())}}}
    path = tmp_path / "demo.json"
    path.write_text(json.dumps(demo, default=float))
    page = _page(path, tmp_path)
    _no_raw_dict(page)
    text = _text(page)
    # the registry's order, not demo.json's sorted keys
    assert text.index("<th>none</th>") < text.index("<th>yaw-rate</th>") < text.index("<th>lateral-force</th>")
    fm = runs["yaw-rate"].evaluation["fmvss126"]
    assert f"<td>{readable(fm['yaw_rate_ratio_1_00'])}</td>" in text
    assert "<b>FAIL</b>" in text                                 # the uncontrolled car spins
    assert page.count("data:image/png;base64,") == 1


def test_report_of_the_golden_demo_json_names_every_amplitude(tmp_path, monkeypatch):
    monkeypatch.setattr(report_html, "_png", lambda *a, **k: "")   # the plots: the test above
    page = report_html.render(json.loads((GOLDEN / "demo.json").read_text()))
    _no_raw_dict(page)
    assert page.count("<h2>Sine with Dwell") == 2


@pytest.mark.parametrize("name", ["compare", "golden-ford"])
def test_report_of_compare_json(name, outputs, tmp_path):
    path = outputs / "compare.json" if name == "compare" else GOLDEN / "ford-compare.json"
    data = json.loads(path.read_text())
    page = _page(path, tmp_path)
    _no_raw_dict(page)
    text = _text(page)
    for a in data["algorithms"]:
        assert f"<td>{a}</td>" in text
    for log in data["logs"]:
        assert f"<td>{Path(log['path']).name}</td>" in text
        for a, r in log["algorithms"].items():
            if r.get("applicable") is False:
                assert "not applicable" in text
            elif r["status"] == "covered":
                assert f"{r['interventions']} (coverage {100 * r['coverage']:.1f} %)" in text
    has_episodes = any(r.get("episodes") for log in data["logs"] for r in log["algorithms"].values())
    assert page.count("data:image/png;base64,") == (1 if has_episodes else 0)   # Ford: no intervention, no timeline
    assert has_episodes == (name == "compare")


def test_study_plots_carry_the_run_parameters_and_fmvss_lines(runs):
    import io
    import matplotlib.pyplot as plt
    from rcp_gateway.studies import plots
    fm = runs["yaw-rate"].evaluation["fmvss126"]
    fig, ax = plt.subplots()
    plots._fmvss_lines(ax, fm)
    got = {ln.get_gid(): ln.get_xdata()[0] for ln in ax.get_lines()}
    assert got == pytest.approx({"fmvss:BOS": fm["bos_s"], "fmvss:COS": fm["cos_s"], "fmvss:COS+1.0 s": fm["cos_s"] + 1.0,
                                 "fmvss:COS+1.75 s": fm["cos_s"] + 1.75})
    plt.close(fig)
    titles = []
    real_save = plots._save
    plots._save = lambda f, p: titles.append(f._suptitle.get_text()) or real_save(f, p)
    try:
        row = {"point": 0, "algorithm": "yaw-rate", "maneuver.mu": 0.7, "case": "imu", "delay_ms": 0.0,
               "yaw_rate_ratio_1_00": 1.0, "sideslip_max_deg": 3.0, "yaw_rate_rmse_dps": 2.0}
        plots.plot_delay({"amplitude_deg": 270.0, "seed": 3, "cases": ["imu"], "algorithms": ["yaw-rate"],
                          "rows": [row]}, io.BytesIO())
        plots.plot_sweep_heatmap({"source": "x/robustness.toml", "maneuver": "sine-with-dwell", "mode": "grid",
                                  "points": [{}], "varied": ["maneuver.mu"], "algorithms": ["yaw-rate"],
                                  "rows": [row]}, io.BytesIO())
    finally:
        plots._save = real_save
    assert "amplitude 270 deg" in titles[0] and "80 km/h" in titles[0] and "seed 3" in titles[0]
    assert "robustness.toml" in titles[1] and "sine-with-dwell" in titles[1] and "1 point (grid)" in titles[1]


@pytest.mark.parametrize("name, expect", [
    ("budget", ["bus-budget", "SAS_Steering", "<td>500000</td>"]),
    ("replay", ["replay", "pacing p50 [ms]"]),
    ("swd.log", ["recording sidecar", "frames recorded", "<td>suv-thesis</td>"]),
])
def test_report_of_the_other_command_outputs(name, expect, outputs, tmp_path):
    path = outputs / f"{name}.json"
    page = _page(path, tmp_path)
    _no_raw_dict(page)
    text = _text(page)
    for e in expect:
        assert e in text, e
    if name == "budget":
        load = json.loads(path.read_text())["load"]
        assert f"{100 * load:.1f} %" in text


@pytest.fixture(scope="module")
def live_outputs(tmp_path_factory):
    """Real outputs of the real-time commands (on python-can's virtual bus, a few seconds) and of
    sim-plant characterize."""
    from sim_plant import characterize
    from sim_plant.cli import main as plant_main
    d = tmp_path_factory.mktemp("live")
    assert cli.main(["run", "--interface", "virtual", "--channel", "rcp-report-live", "--algorithm", "yaw-rate",
                     "--duration", "1", "--json", str(d / "run.json")]) == 0
    assert cli.main(["run", "--interface", "virtual", "--channel", "rcp-report-listen", "--listen-only",
                     "--duration", "1", "--json", str(d / "listen.json")]) == 0
    assert plant_main(["run", "--interface", "virtual", "--channel", "rcp-report-plant", "--maneuver", "straight",
                       "--json", str(d / "plant.json")]) == 0
    assert characterize.main(["--json", str(d / "characterize.json")]) == 0
    return d


@pytest.mark.parametrize("name, heading", [("run", "run: the gateway in real time"),
                                           ("listen", "compare: algorithms in shadow mode on logs"),
                                           ("plant", "sim-plant run"),
                                           ("characterize", "sim-plant characterize")])
def test_report_of_the_real_time_commands_and_characterize(name, heading, live_outputs, tmp_path):
    path = live_outputs / f"{name}.json"
    page = _page(path, tmp_path)
    assert f"<p class='kind'>{heading}" in page
    _no_raw_dict(page)
    data = json.loads(path.read_text())
    if name == "run":                  # no plant on the bus: the count is shown with its coverage, never bare
        assert data["interventions"]["yaw-rate"]["status"] == "uncovered"
        assert "<td>0 (uncovered" in page
    if name == "characterize":
        assert f"<td>{readable(data['delta_0p3g_deg'])}</td>" in page


@pytest.mark.parametrize("data, heading", [
    ({"reference": "yaw-rate", "scaled": "lateral-force", "gain": "force_gain", "maneuver": {"amplitude_deg": 270.0}},
     "study equal-brake"),
    ({"amplitudes": ["270"], "roads": {"dry": 1.0}, "shares": {"claim": 0.5}, "points": []}, "study claims"),
    ({"best_fixed": {}, "dynamic": {}, "paper": {}, "maneuver": {"speed_kph": 80.0, "amplitude_deg": 150.0}},
     "study allocation"),
    ({"vehicle": "suv", "delta_0p3g_deg": 35.51234}, "sim-plant characterize"),
])
def test_every_other_json_kind_renders_as_readable_tables(data, heading):
    page = report_html.render(data)
    assert heading in page
    _no_raw_dict(page)
    if "maneuver" in data:
        assert "amplitude [deg]" in _text(page)
    if "delta_0p3g_deg" in data:
        assert "<td>35.51</td>" in page


def test_report_on_an_unknown_json_is_one_line(tmp_path, capsys):
    path = tmp_path / "x.json"
    path.write_text('{"foo": 1}')
    assert cli.main(["report", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not the JSON of an rcp-gateway or sim-plant command" in err


# --------------------------------------------------------------------------- --interactive

def test_interactive_figure_holds_the_same_content(runs):
    pytest.importorskip("plotly")
    from rcp_gateway.lockstep.run_plots_interactive import runs_plotly
    fig = runs_plotly(runs, run_title("sine-with-dwell", AMP, 0, "suv-thesis"))
    names = [t.name for t in fig.data]
    assert {"none", "yaw-rate", "lateral-force", "yaw-rate reference", "yaw-rate FL", "lateral-force RR",
            "yaw-rate FMVSS limit 35 %", "yaw-rate FMVSS limit 20 %"} <= set(names)
    tr = runs["yaw-rate"].truth
    fm = metrics.fmvss126(tr["t"], tr["steering_wheel_angle"], tr["yaw_rate"], tr["lateral_accel"])
    lim = next(t for t in fig.data if t.name == "yaw-rate FMVSS limit 35 %")
    np.testing.assert_allclose(lim.x, [fm.cos_s + 1.0, fm.cos_s + 1.75])
    np.testing.assert_allclose(lim.y, [0.35 * fm.first_peak_yaw_rate / metrics.DEG * -fm.initial_steer_direction] * 2)
    xs = sorted({round(s.x0, 9) for s in fig.layout.shapes})
    t_none = runs["none"].truth
    fm0 = metrics.fmvss126(t_none["t"], t_none["steering_wheel_angle"], t_none["yaw_rate"], t_none["lateral_accel"])
    np.testing.assert_allclose(xs, [fm0.bos_s, fm0.cos_s, fm0.cos_s + 1.0, fm0.cos_s + 1.75], atol=1e-9)
    bars = next(t for t in fig.data if t.name.startswith("yaw-rate: "))
    eps = runs["yaw-rate"].interventions["yaw-rate"]["episodes"]
    assert bars.name == f"yaw-rate: {len(eps)} interventions"
    assert [x for x in bars.x if x is not None] == [v for e in eps for v in (e["start"], e["end"])]
    colours = {t.line.color for t in fig.data if t.name.endswith(" FL")}
    assert colours == {"#9467bd"} and len({t.line.dash for t in fig.data if t.name.endswith(" FL")}) == 2


def test_report_interactive_is_one_self_contained_page(outputs, tmp_path):
    pytest.importorskip("plotly")
    out = tmp_path / "i.html"
    assert cli.main(["report", str(outputs / "simulate.json"), "--interactive", "--html", str(out)]) == 0
    page = out.read_text()
    assert "Plotly.newPlot" in page
    outside = re.sub(r"<script[^>]*>.*?</script>", "", page, flags=re.S)    # plotly.js itself inlined
    assert "<script" not in outside and "data:image/png" not in outside      # nothing fetched, no static plot
    _no_raw_dict(outside)
