"""A recording made with `run --time-scale N` (every clock N times slower) is compared on the
plant's time: N from its sidecar, or given (`compare --time-scale N`); without it, the same
frames stretched N times look like another, slower car. Built here from a lockstep recording
stretched 8 times, as the live recorder would have stamped it."""
import json

import can
import pytest

from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
from rcp_gateway.cli import main as cli
from rcp_gateway.lockstep.compare import compare_log, recorded_time_scale
from rcp_gateway.lockstep.simulate import simulate
from rcp_gateway.logs.recorder import Recorder

SCALE = 8.0
ALGOS = ("yaw-rate",)
CYCLE_S = 1.0 / 200.0


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ts")
    rec = Recorder(folder / "swd.log", metadata={"algorithm": "yaw-rate"})
    simulate("sine-with-dwell", "yaw-rate", maneuver_params={"amplitude_deg": 270}, bus_listeners=(rec,))
    rec.stop()
    with can.LogReader(str(rec.path)) as reader:
        frames = list(reader)
    t0 = frames[0].timestamp
    stretched = folder / "swd-x8.log"
    with can.Logger(str(stretched)) as out:
        for m in frames:
            m.timestamp = t0 + (m.timestamp - t0) * SCALE
            out.on_message_received(m)
    return {"plain": rec.path, "stretched": stretched, "folder": folder,
            "vehicle": ControllerVehicleParams.from_toml()}


def _sidecar(path, configuration):
    side = path.parent / (path.name + ".json")
    side.write_text(json.dumps({"configuration": configuration}))
    return side


def _spans(result):
    return [(e["start"], e["duration"]) for e in result.algorithms["yaw-rate"].episodes]


def test_the_sidecars_time_scale_gives_the_plant_time_result(logs, tmp_path):
    plain = compare_log(logs["plain"], ALGOS, vehicle=logs["vehicle"])
    path = tmp_path / "live.log"
    path.write_bytes(logs["stretched"].read_bytes())
    _sidecar(path, {"command": "run", "time_scale": SCALE})
    scaled = compare_log(path, ALGOS, vehicle=logs["vehicle"])
    assert (scaled.time_scale, scaled.time_scale_from) == (SCALE, "sidecar")
    assert plain.time_scale == 1.0 and plain.time_scale_from == "sidecar: no time_scale"
    a, b = plain.algorithms["yaw-rate"], scaled.algorithms["yaw-rate"]
    assert a.interventions >= 1 and b.interventions == a.interventions
    for (s1, d1), (s2, d2) in zip(_spans(plain), _spans(scaled)):
        # candump keeps 1 us: the stretched stamps, divided back, move frames by < 0.2 us;
        # one that crosses a cycle boundary moves an edge by a cycle at most
        assert abs((s2 - scaled.first_cycle_s) - (s1 - plain.first_cycle_s)) <= CYCLE_S + 1e-9
        assert abs(d2 - d1) <= 2 * CYCLE_S + 1e-9
    assert abs(scaled.duration_s - plain.duration_s) < 1e-3
    assert abs(scaled.cycles - plain.cycles) <= 2
    # start/end stay the file's own stamps
    assert scaled.end_s - scaled.start_s == pytest.approx(SCALE * scaled.duration_s)


def test_without_a_scale_the_stretched_log_is_another_car_and_says_so(logs):
    res = compare_log(logs["stretched"], ALGOS, vehicle=logs["vehicle"])
    assert (res.time_scale, res.time_scale_from) == (1.0, "no sidecar")
    plain = compare_log(logs["plain"], ALGOS, vehicle=logs["vehicle"])
    assert res.duration_s == pytest.approx(SCALE * plain.duration_s, rel=1e-6)
    assert res.cycles > 7 * plain.cycles


def test_a_given_scale_wins_over_the_sidecar(logs, tmp_path):
    path = tmp_path / "live.log"
    path.write_bytes(logs["stretched"].read_bytes())
    _sidecar(path, {"time_scale": 2.0})
    res = compare_log(path, ALGOS, vehicle=logs["vehicle"], time_scale=SCALE)
    assert (res.time_scale, res.time_scale_from) == (SCALE, "given")
    plain = compare_log(logs["plain"], ALGOS, vehicle=logs["vehicle"])
    assert res.algorithms["yaw-rate"].interventions == plain.algorithms["yaw-rate"].interventions


@pytest.mark.parametrize("content, reason", [
    ("{not json", "sidecar unreadable"),
    ('{"configuration": {"time_scale": "fast"}}', "outside 1-100, not used"),
    ('{"configuration": {"time_scale": 0.5}}', "outside 1-100, not used"),
    ('{"configuration": {"time_scale": true}}', "outside 1-100, not used"),
    ('{"configuration": {}}', "sidecar: no time_scale"),
    ('[1, 2]', "sidecar: no time_scale"),
])
def test_a_sidecar_that_says_nothing_usable_costs_only_the_scale(logs, tmp_path, content, reason):
    path = tmp_path / "x.log"
    path.write_bytes(logs["plain"].read_bytes())
    (tmp_path / "x.log.json").write_text(content)
    scale, why = recorded_time_scale(path)
    assert scale == 1.0 and reason in why
    res = compare_log(path, ALGOS, vehicle=logs["vehicle"])
    assert res.time_scale == 1.0 and reason in res.time_scale_from
    assert res.algorithms["yaw-rate"].interventions >= 1


def test_impossible_scales_are_refused(logs):
    for bad in (0.0, 0.5, -1.0, 101.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="time scale"):
            compare_log(logs["plain"], ALGOS, vehicle=logs["vehicle"], time_scale=bad)


def test_cli_time_scale(logs, tmp_path, capsys):
    out = tmp_path / "c.json"
    assert cli.main(["compare", str(logs["stretched"]), "--algorithms", "yaw-rate",
                     "--time-scale", "8", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "recorded at time scale 8 (given): compared on the plant's time" in text
    lg = json.loads(out.read_text())["logs"][0]
    assert lg["time_scale"] == 8.0 and lg["time_scale_from"] == "given"
    assert cli.main(["compare", str(logs["stretched"]), "--time-scale", "0.5"]) != 0
    err = capsys.readouterr().err.strip()
    assert "--time-scale" in err and "outside 1-100" in err and "\n" not in err
