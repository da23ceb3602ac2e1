"""Offline comparison: a recorded lockstep run, compared offline, gives the live run's
interventions in every format (MDF 4 too); bad frames are counted, not fatal; the CLI and its JSON."""
import importlib.util
import json
import math

import can
import pytest

from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
from rcp_gateway.runtime.snapshot import SensorSnapshot
from rcp_gateway.cli import main as cli
from rcp_gateway.lockstep.compare import compare_log, compare_logs
from rcp_gateway.logs.recorder import Recorder
from rcp_gateway.lockstep.simulate import simulate
from rcp_gateway.inputs.sources import InputSource, NativeSource
from rcp_gateway.wire.codec import Codec
from rcp_gateway.wire.own_frames import frames_sent_in

# .mf4: python-can's MF4Writer on asammdf (the test extra has it; extra `mdf`)
HAVE_ASAMMDF = importlib.util.find_spec("asammdf") is not None
FORMATS = (".log", ".asc", ".blf", ".trc", ".csv") + ((".mf4",) if HAVE_ASAMMDF else ())
ALGOS = ("yaw-rate", "lateral-force")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One lockstep Sine with Dwell (yaw-rate active, lateral-force shadow), recorded in every format."""
    folder = tmp_path_factory.mktemp("rec")
    recorders = {ext: Recorder(folder / f"swd{ext}", metadata={"algorithm": "yaw-rate", "seed": 0})
                 for ext in FORMATS}
    run = simulate("sine-with-dwell", "yaw-rate", shadows=("lateral-force",),
                   maneuver_params={"amplitude_deg": 270}, bus_listeners=tuple(recorders.values()))
    c = run.counters
    bus_frames = c["plant_node"]["frames_sent"] + c["gateway"]["frames_sent"]
    sidecars = {ext: r.stop(bus_frames=bus_frames) for ext, r in recorders.items()}
    return {"run": run, "paths": {ext: r.path for ext, r in recorders.items()}, "sidecars": sidecars,
            "bus_frames": bus_frames, "vehicle": ControllerVehicleParams.from_toml()}


@pytest.mark.parametrize("ext", FORMATS)
def test_offline_comparison_reproduces_the_live_interventions(recorded, ext):
    run = recorded["run"]
    assert run.interventions["yaw-rate"]["count"] >= 1 and run.interventions["lateral-force"]["count"] >= 1
    res = compare_log(recorded["paths"][ext], ALGOS, vehicle=recorded["vehicle"])
    assert res.rejected == 0 and res.log_problems == 0
    assert res.aligned_to_status and res.cycles == run.counters["gateway"]["cycles"]
    assert res.output_frames == frames_sent_in(res.cycles, 200.0)     # the DBC's gateway frames
    for name in ALGOS:                     # active and shadow alike
        live = run.interventions[name]
        got = res.algorithms[name]
        assert got.applicable and got.interventions == live["count"], name
        for a, b in zip(got.episodes, live["episodes"], strict=True):
            assert a["wheels"] == b["wheels"]
            assert a["start"] == pytest.approx(b["start"], abs=1e-6)
            assert a["end"] == pytest.approx(b["end"], abs=1e-6)
            assert a["peak_pressure_bar"] == pytest.approx(b["peak_pressure_bar"], abs=1e-6)


@pytest.mark.parametrize("ext", FORMATS)
def test_the_sidecar_checks_frames_recorded_against_the_bus(recorded, ext):
    side = recorded["sidecars"][ext]
    on_disk = json.loads((recorded["paths"][ext].parent / f"swd{ext}.json").read_text())
    assert on_disk["frames_recorded"] == side["frames_recorded"] == recorded["bus_frames"]
    v = on_disk["verification"]
    assert v["ok"] and v["errors"] == [], v
    assert v["frames_read_back"] == recorded["bus_frames"] and v["payloads_identical"]
    assert v["max_timestamp_error_s"] <= v["timestamp_resolution_s"] + 1e-9
    assert set(on_disk["versions"]) >= {"rcp-gateway", "python-can", "cantools"}
    assert on_disk["configuration"] == {"algorithm": "yaw-rate", "seed": 0}
    assert sum(on_disk["frames_by_id"].values()) == recorded["bus_frames"]


def test_the_sidecar_catches_a_recording_that_lost_frames(tmp_path):
    rec = Recorder(tmp_path / "x.log")
    for i in range(5):
        rec(can.Message(timestamp=i * 0.01, arbitration_id=0x0C0, data=bytes(8), is_extended_id=False))
    side = rec.stop(bus_frames=6)
    assert not side["verification"]["ok"]
    assert "the bus carried 6" in " ".join(side["verification"]["errors"])


def test_the_sine_with_dwell_is_evaluated_from_the_logged_signals(recorded):
    res = compare_log(recorded["paths"][".blf"], ("yaw-rate",), vehicle=recorded["vehicle"])
    ev = res.evaluation
    assert ev["sine_with_dwell"] and {"steering_wheel_angle", "yaw_rate", "lateral_accel"} <= set(ev["from_bus"])
    assert "thesis_indexes" in ev["omitted"]                # the path is not on the bus
    live = recorded["run"].evaluation["fmvss126"]
    assert ev["fmvss126"]["pass"] == live["pass"]
    # sensors with noise at 200 Hz vs the plant's truth at 1 kHz
    assert ev["fmvss126"]["lateral_displacement_m"] == pytest.approx(live["lateral_displacement_m"], abs=0.2)


def _filtered(src, dst, drop_ids=(), insert=()):
    lines = src.read_text().splitlines(keepends=True)
    keep = [ln for ln in lines if not any(f" {i:03X}#" in ln for i in drop_ids)]
    for k, ln in sorted(insert, reverse=True):
        t = float(keep[k - 1].split(")")[0].lstrip("("))     # the preceding frame's time
        keep.insert(k, ln.format(t=t, past=t - 0.4) + "\n")
    dst.write_text("".join(keep))
    return dst


def test_an_algorithm_without_its_inputs_is_not_applicable(recorded, tmp_path):
    path = _filtered(recorded["paths"][".log"], tmp_path / "nohub.log", drop_ids=(0x100,))
    res = compare_log(path, ALGOS, vehicle=recorded["vehicle"])
    lf = res.algorithms["lateral-force"]
    assert not lf.applicable and lf.interventions is None and lf.missing_inputs == ("lateral_force",)
    assert res.algorithms["yaw-rate"].applicable and res.algorithms["yaw-rate"].interventions >= 1
    d = res.to_dict()["algorithms"]["lateral-force"]
    assert d["missing_inputs"] == ["lateral_force"] and "not applicable" in d["reason"]


def test_bad_frames_are_counted_and_the_good_ones_still_used(recorded, tmp_path):
    # garbage, a wrong DLC for a known ID, unknown IDs, a frame stamped in the past
    path = _filtered(recorded["paths"][".log"], tmp_path / "bad.log", insert=[
        (100, "garbage garbage"),
        (200, "({t:.6f}) vcan0 0D0#0011 R"),             # IMU_YawRateAccel with 2 bytes
        (300, "({t:.6f}) vcan0 7FF#0011223344556677 R"),
        (301, "({t:.6f}) vcan0 12345678#00 R"),
        (1000, "({past:.6f}) vcan0 123#00 R"),            # unknown and 0.4 s in the past
    ])
    res = compare_log(path, ALGOS, vehicle=recorded["vehicle"])
    assert res.rejected_by_reason == {"unknown_id": 3, "wrong_dlc": 1}
    assert res.log_problems_by_kind == {"parse": 1, "non_monotonic": 1}
    assert [p["line"] for p in res.problems] == [101, 1005]
    assert all(p["text"].startswith(f"{path}:") for p in res.problems)
    run = recorded["run"]
    for name in ALGOS:
        assert res.algorithms[name].interventions == run.interventions[name]["count"]


def test_a_long_gap_is_skipped_not_run_cycle_by_cycle(tmp_path):
    codec = Codec()
    lines = []
    for t in (0.0, 0.01, 0.02, 3600.0, 3600.01):
        msg = codec.message("SAS_Steering", {"steering_wheel_angle": 0.0, "steering_wheel_rate": 0.0,
                                             "sas_counter": 0}, t)
        lines.append(f"({t:.6f}) vcan0 0C0#{msg.data.hex().upper()} R\n")
    path = tmp_path / "gap.log"
    path.write_text("".join(lines))
    res = compare_log(path, ("yaw-rate",))
    assert res.gaps_skipped == 1 and res.cycles < 1000
    assert res.log_problems_by_kind == {"time_gap": 1}
    # only steering on the bus: the yaw-rate ESC lacks yaw rate and wheel speeds
    assert res.algorithms["yaw-rate"].missing_inputs == ("wheel_speed", "yaw_rate")


def test_an_empty_log_has_no_applicable_algorithm(tmp_path):
    path = tmp_path / "empty.blf"
    path.write_bytes(b"")
    d = compare_logs([path], ALGOS)
    lg = d["logs"][0]
    assert lg["frames"] == 0 and lg["cycles"] == 0 and lg["problems"][0]["kind"] == "empty"
    assert d["total"] == {"yaw-rate": None, "lateral-force": None}


class _SteeringOnly:
    """A foreign source: fills SAS_Steering only, has no yaw-rate sensor."""
    name = "steering-only"
    expected_frames = ("SAS_Steering",)
    frame_timeouts = {"SAS_Steering": 0.5}
    missing_inputs = frozenset({"yaw_rate", "lateral_accel", "longitudinal_accel"})
    inputs_declared = True
    channel = None
    output_ids = frozenset()

    def __init__(self):
        self.codec = Codec()

    def frames(self, msg):
        return [self.codec.decode(msg)] if msg.arbitration_id == 0x0C0 else []

    def is_output(self, msg):
        return False

    def reset(self):
        pass

    def report(self):
        return {}


def test_a_source_that_lacks_an_input_is_not_applicable_up_front(recorded):
    src = _SteeringOnly()
    assert isinstance(src, InputSource) and isinstance(NativeSource(), InputSource)
    res = compare_log(recorded["paths"][".csv"], ALGOS, source=src, vehicle=recorded["vehicle"])
    assert res.source == "steering-only"
    for name in ALGOS:     # the source says it has no yaw-rate sensor
        missing = res.algorithms[name].missing_inputs
        # the force loop reads no gyro: the source's missing inputs do not rule it out
        assert res.algorithms[name].applicable == (name == "lateral-force")
        assert ("yaw_rate" in missing) == (name != "lateral-force")
    # not aligned to a status frame: the last cycle is at the last frame, every SAS frame is used
    assert res.decoded == {"SAS_Steering": res.frames_by_id["0x0C0"]} and res.ignored_frames > 0


def test_snapshot_frame_timeouts_and_missing_inputs():
    codec = Codec()
    frame = codec.decode(codec.message("SAS_Steering", {"steering_wheel_angle": 0.1, "steering_wheel_rate": 0.0,
                                                        "sas_counter": 0}))
    default = SensorSnapshot(codec, ("SAS_Steering",))
    longer = SensorSnapshot(codec, ("SAS_Steering",), frame_timeouts={"SAS_Steering": 0.5},
                            missing_inputs={"yaw_rate"})
    for s in (default, longer):
        s.update(frame, 0.0)
    assert default.stale_frames(0.3) == ("SAS_Steering",)          # 4 x 10 ms
    assert longer.stale_frames(0.3) == () and longer.stale_frames(0.6) == ("SAS_Steering",)
    assert longer.inputs(0.3).yaw_rate is None and math.isnan(default.inputs(0.3).yaw_rate)
    with pytest.raises(ValueError, match="not expected"):
        SensorSnapshot(codec, ("SAS_Steering",), frame_timeouts={"WHL_SPD": 0.1})
    with pytest.raises(ValueError, match="positive"):
        SensorSnapshot(codec, ("SAS_Steering",), frame_timeouts={"SAS_Steering": 0.0})


def test_cli_compare_writes_the_documented_json(recorded, tmp_path, capsys):
    out = tmp_path / "c.json"
    paths = [str(recorded["paths"][".log"]), str(recorded["paths"][".trc"])]
    assert cli.main(["compare", *paths, "--algorithms", "yaw-rate,lateral-force", "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert [lg["path"] for lg in d["logs"]] == paths
    for lg in d["logs"]:
        assert {"path", "frames", "duration_s", "algorithms", "rejected_by_reason", "log_problems"} <= set(lg)
        for name in ALGOS:
            assert {"interventions", "episodes"} <= set(lg["algorithms"][name])
            for e in lg["algorithms"][name]["episodes"]:
                assert {"start", "duration", "wheels", "peak_pressure_bar"} <= set(e)
    run = recorded["run"]
    assert d["total"] == {n: 2 * run.interventions[n]["count"] for n in ALGOS}
    printed = capsys.readouterr().out
    assert "total over 2 log(s)" in printed and "yaw-rate" in printed


@pytest.mark.parametrize("argv, fragment", [
    (["compare", "no-such.log"], "no such file"),
    (["compare", "x.json"], "unknown log format"),
    (["compare", "{log}", "--algorithms", "bogus"], "unknown algorithm"),
    (["compare", "{log}", "--rate-hz", "5"], "outside 50-1000 Hz"),
    (["compare", "{log}", "--map", "no-such-map.toml"], "no-such-map.toml"),
])
def test_cli_compare_errors_are_one_line(recorded, argv, fragment, capsys):
    argv = [a.replace("{log}", str(recorded["paths"][".log"])) for a in argv]
    assert cli.main(argv) != 0
    err = capsys.readouterr().err.strip()
    assert fragment in err and "\n" not in err and "Traceback" not in err


def test_cli_compare_has_help():
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-m", "rcp_gateway.cli.main", "compare", "--help"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "--algorithms" in out.stdout and "--map" in out.stdout
