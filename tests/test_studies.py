"""The studies: sweep config validation, local == Dask sweep, the worst-case search beats
(or equals) the Sine with Dwell within its constraints, the delay trend, the HTML report.
Each test runs only a handful of closed-loop runs (~0.5-2 s each)."""
import base64
import json
import math
import sys

import numpy as np
import pytest

from rcp_gateway.evaluation.thesis import THESIS_RESULTS
from rcp_gateway.studies import delay, plots, sweep, worst_case
from rcp_gateway.cli import main as cli

DEG = math.pi / 180.0


def parse(text):
    import tomllib
    return sweep.parse_sweep(tomllib.loads(text), "t.toml")


GOOD = """
[sweep]
algorithms = ["yaw-rate", "lateral-force"]
[fixed]
maneuver.amplitude_deg = 270.0
[vary]
maneuver.mu = [0.8, 1.0]
sensors.imu_delay_ms = [0.0, 30.0]
"""


def test_shipped_examples_parse():
    for name in ("robustness", "allocation-weights", "split-mu"):
        s = sweep.load_sweep(name)
        assert s.points and s.varied
    s = parse(GOOD)
    assert len(s.points) == 4 and len(s.tasks()) == 8
    assert s.points[1] == {"maneuver.amplitude_deg": 270.0, "maneuver.mu": 0.8, "sensors.imu_delay_ms": 30.0}


def test_random_sample_is_seeded_and_in_range():
    text = """
[sweep]
mode = "random"
samples = 5
seed = 3
[vary]
vehicle.mass = { min = 1700, max = 2100 }
allocation.method = ["qp", "rule"]
"""
    a, b = parse(text), parse(text)
    assert a.points == b.points and len(a.points) == 5
    assert all(1700 <= p["vehicle.mass"] <= 2100 for p in a.points)
    assert parse(text.replace("seed = 3", "seed = 4")).points != a.points


@pytest.mark.parametrize("text, fragment", [
    ("[vary]\nmaneuver.amplitud_deg = [1.0]", "unknown parameter maneuver.amplitud_deg"),
    ("[vary]\nroad.mu = [1.0]", "unknown section 'road'"),
    ("[sweep]\nmod = 'grid'\n[vary]\nmaneuver.mu = [1.0]", "unknown key [sweep] mod"),
    ("[vary]\nmaneuver.mu = []", "empty list"),
    ("[sweep]\n[vary]\n", "[vary] is empty"),
    ("[vary]\nmaneuver.mu = [0.5, 3.0]", "maneuver.mu[1]: 3.0 outside (0, 2]"),
    ("[vary]\nsensors.imu_delay_ms = [-5.0]", "outside [0, 1000] ms"),
    ("[vary]\nmaneuver.mu = 0.5", "a grid needs a list"),
    ("[sweep]\nmode = 'random'\nsamples = 3\n[vary]\nmaneuver.mu = { min = 0.9, max = 0.5 }",
     "min (0.9) must be less than max (0.5)"),
    ("[sweep]\nmode = 'random'\n[vary]\nmaneuver.mu = { min = 0.5, max = 0.9 }", "samples must be an integer"),
    ("[sweep]\nmode = 'random'\nsamples = 2\n[vary]\nmaneuver.mu = { lo = 0.5, max = 0.9 }", "{ min = .., max = .. }"),
    ("[vary]\nmaneuver.mu_left = [0.3]", "split-mu needs both"),
    ("[sweep]\nalgorithms = ['yaw-rate']\n[vary]\ncontroller.moment_gain = [0.5]", "applies to combined only"),
    ("[sweep]\nalgorithms = ['fuzzy']\n[vary]\nmaneuver.mu = [1.0]", "unknown algorithm 'fuzzy'"),
    ("[sweep]\nmode = 'grid'\nsamples = 3\n[vary]\nmaneuver.mu = [1.0]", "for mode = \"random\" only"),
    ("[fixed]\nmaneuver.mu = 1.0\n[vary]\nmaneuver.mu = [1.0]", "both in [fixed] and in [vary]"),
    ("[vary]\nvehicle.mass = [100.0]", "sprung_mass must be > 0"),
])
def test_config_errors_are_clear(text, fragment):
    with pytest.raises(sweep.SweepConfigError) as e:
        parse(text)
    assert fragment in str(e.value)


def test_cli_config_errors_are_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[vary]\nvehicle.mas = [1.0]\n")
    assert cli.main(["sweep", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "unknown parameter vehicle.mas" in err
    assert cli.main(["sweep", str(tmp_path / "missing.toml")]) == 2
    assert "not found" in capsys.readouterr().err


def test_missing_dask_gives_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    with pytest.raises(RuntimeError, match=r"pip install 'rcp-gateway\[cluster\]'"):
        sweep.run_tasks([{}], scheduler="tcp://127.0.0.1:1")


SMALL = """
[sweep]
algorithms = ["yaw-rate", "lateral-force"]
[fixed]
maneuver.amplitude_deg = 200.0
[vary]
maneuver.mu = [0.7, 0.85, 1.0]
"""


def test_small_sweep_local_processes_and_dask_give_identical_tables(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    s = parse(SMALL)
    local = sweep.run_sweep(s, workers=2)
    assert local["execution"]["executor"] == "processes"
    assert [(r["point"], r["algorithm"]) for r in local["rows"]] == [
        (i, a) for i in range(3) for a in ("yaw-rate", "lateral-force")]
    assert not any(r["error"] for r in local["rows"]), [r["error"] for r in local["rows"]]
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        on_dask = sweep.run_sweep(s, scheduler=cluster.scheduler_address)
    assert on_dask["execution"]["executor"] == "dask"
    a, b = sweep.deterministic_rows(local["rows"]), sweep.deterministic_rows(on_dask["rows"])
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    # the results are real closed-loop numbers
    for r in a:
        assert r["pass"] in (True, False) and r["interventions"] >= 1 and r["sideslip_max_deg"] > 0
    # CSV: one header, one line per run
    csv_text = sweep.to_csv(local)
    assert csv_text.splitlines()[0].startswith("point,algorithm,maneuver.amplitude_deg,maneuver.mu,pass,")
    assert len(csv_text.splitlines()) == 7


def test_generalised_swd_contains_the_fmvss_sine_with_dwell():
    from sim_plant.maneuvers import make_maneuver
    m = make_maneuver("sine-with-dwell", amplitude_deg=270.0)
    steer = worst_case.decode(worst_case.sine_with_dwell_point())
    t = np.arange(0.0, m.duration, 1e-3)
    assert np.max(np.abs(steer(t) - m.steering_wheel_angle(t))) < 1e-12
    assert worst_case.make_steer_maneuver(steer).duration == pytest.approx(m.duration)
    # every point of the unit cube decodes to an input within the bounds
    rng = np.random.default_rng(0)
    for x in rng.random((200, 7)):
        assert worst_case.check_constraints(worst_case.decode(x))["ok"]


@pytest.fixture(scope="module")
def search():
    return worst_case.worst_case_search("yaw-rate", budget=14, starts=4, local=1, seed=0, workers=2)


def test_worst_case_search_is_at_least_as_bad_as_the_swd_and_within_bounds(search):
    b = worst_case.Bounds()
    best, swd = search["best"], search["swd"]
    assert swd["stage"] == "swd" and swd["input"]["a1_deg"] == 270.0
    assert search["evaluations"] == 14
    assert len({tuple(h["x"]) for h in search["history"]}) >= 10, "a real search visits new inputs"
    assert best["cost"] >= swd["cost"]
    assert best["cost"] == max(h["cost"] for h in search["history"])
    # the constraints, measured on the returned input sampled at the steering step and at 1 ms
    steer = worst_case.GeneralisedSwdSteer(**best["input"])
    for dt in (0.01, 0.001):
        t = np.arange(0.0, steer.t_cos + worst_case.TAIL_S, dt)
        d = steer(t) / DEG
        assert np.max(np.abs(d)) <= b.angle_max_deg + 1e-9
        assert np.max(np.abs(np.diff(d))) <= b.rate_max_dps * dt * (1 + 1e-9)
    # the reported cost is the cost of that input (deterministic re-run)
    again = worst_case.evaluate_input(best["x"], "yaw-rate")
    assert again["cost"] == pytest.approx(best["cost"], rel=0, abs=1e-12)


def test_delay_never_makes_the_yaw_rate_esc_better():
    data = delay.run_delay_study((0.0, 50.0, 100.0), ("imu",), ("yaw-rate",), workers=2)
    rows = sorted(data["rows"], key=lambda r: r["delay_ms"])
    assert all(r["pass"] for r in rows)                      # thesis Table 3.2: still passes
    # The ratio itself is no measure of the delay here: the ESC removes the yaw by COS + 1 s at
    # every delay (K&C car, issue 12: +0.21 / -0.11 / -0.12 % at 0 / 50 / 100 ms; seeds 0-3 give
    # 0.20-0.22 % at 0 ms: a delayed ESC ends slightly past zero, not worse in magnitude).
    assert all(abs(r["yaw_rate_ratio_1_00"]) < 1.0 for r in rows)   # thesis: 1.48-5.4 %
    beta = [r["sideslip_max_deg"] for r in rows]
    # the delay shows in the sideslip: a trend up, never down by more than 0.25 deg (measured on
    # the K&C car: 7.07 / 8.95 / 8.99 deg at 0 / 50 / 100 ms), clearly up at 100 ms
    assert all(b2 >= b1 - 0.25 for b1, b2 in zip(beta, beta[1:])) and beta[2] > beta[0] + 1.0
    assert data["limits"] == {"imu": {"yaw-rate": None}}
    assert "passes through 100 ms" in delay.format_delay_table(data)


def _png_ok(buf):
    assert buf.getvalue()[:8] == b"\x89PNG\r\n\x1a\n" and len(buf.getvalue()) > 5000


def _fake_rows(varied):
    rows = []
    for i, (mu, d) in enumerate([(0.7, 0.0), (0.7, 50.0), (1.0, 0.0), (1.0, 50.0)]):
        for a in ("yaw-rate", "lateral-force"):
            rows.append({"point": i, "algorithm": a, varied[0]: mu, varied[1]: d, "pass": True,
                         "yaw_rate_ratio_1_00": 0.1 * i, "yaw_rate_ratio_1_75": 0.0, "lateral_displacement_m": 3.0,
                         "interventions": 1 + i % 2, "path_departure_m": 2.0, "yaw_angle_deg": 20.0,
                         "sideslip_max_deg": 6.0 + i, "roll_max_deg": 5.0, "yaw_rate_rmse_dps": 7.0,
                         "brake_input_bar_s": 40.0, "error": None, "case": "imu", "delay_ms": d})
    return rows


def test_report_renders_every_plot_type(search, tmp_path):
    import io
    varied = ["maneuver.mu", "sensors.imu_delay_ms"]
    sw = {"source": "t.toml", "mode": "grid", "maneuver": "sine-with-dwell", "algorithms": ["yaw-rate", "lateral-force"],
          "varied": varied, "points": [{}] * 4, "rows": _fake_rows(varied),
          "execution": {"runs": 8, "wall_s": 1.0, "executor": "local"}}
    buf = io.BytesIO()
    plots.plot_sweep_heatmap(sw, buf)
    _png_ok(buf)
    dl = {"study": "delay", "amplitude_deg": 270.0, "seed": 0, "delays_ms": [0.0, 50.0], "cases": ["imu"],
          "algorithms": ["yaw-rate", "lateral-force"], "rows": [r for r in _fake_rows(varied) if r["point"] < 2],
          "thesis": THESIS_RESULTS["delay_sim"]}
    buf = io.BytesIO()
    plots.plot_delay(dl, buf)
    _png_ok(buf)
    wc = {"study": "worst-case", "searches": {"yaw-rate": search},
          "cross": {"yaw-rate": {"yaw-rate": search["best"]}}, "thesis": THESIS_RESULTS["worst_case_sim"]}
    for fn in (plots.plot_worst_case, plots.plot_worst_case_history):
        buf = io.BytesIO()
        fn(wc, buf)
        _png_ok(buf)
    # whole reports: self-contained (no external resource), with the inlined images
    for name, data, n_img in (("sweep", sw, 3), ("delay", dl, 1), ("worst", wc, 2)):
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(data, default=sweep.plain))
        assert cli.main(["report", str(path), "--html", str(tmp_path / f"{name}.html")]) == 0
        text = (tmp_path / f"{name}.html").read_text()
        assert text.count("data:image/png;base64,") == n_img
        assert "http" not in text and "src=\"/" not in text
        first = text.split("data:image/png;base64,")[1].split('"')[0]
        assert base64.b64decode(first)[:4] == b"\x89PNG"


def test_report_of_a_run(tmp_path):
    path = tmp_path / "run.json"
    assert cli.main(["simulate", "--algorithm", "yaw-rate", "--json", str(path)]) == 0
    assert cli.main(["report", str(path)]) == 0
    text = path.with_suffix(".html").read_text()
    assert text.count("data:image/png;base64,") == 1 and "yaw rate ratio at COS+1.0 s" in text
    bad = tmp_path / "x.json"
    bad.write_text("{}")
    assert cli.main(["report", str(bad)]) == 2
