"""MDF 4 recordings (`simulate --record x.mf4`) and `rcp-gateway run --record` (issue 17 item 3):
the MF4 round-trips through compare with the live run's interventions; a killed run leaves
its journal readable; `run --record` has every frame received and sent, in time order."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import pytest

from rcp_gateway.cli import main as cli
from rcp_gateway.lockstep.compare import compare_log
from rcp_gateway.logs import recorder as recorder_mod
from rcp_gateway.logs.reader import read_log
from rcp_gateway.wire.fuzz import Scenario
from rcp_gateway.wire.own_frames import gateway_output_ids

ROOT = Path(__file__).resolve().parents[1]
GATEWAY_IDS = gateway_output_ids()     # the DBC's frames of the gateway node


# -- MDF 4 ---------------------------------------------------------------------------------------------

def test_simulate_record_mf4_round_trips_through_compare(tmp_path, capsys):
    """Done when: `simulate --record x.mf4` compares to the live run's interventions, episode by episode."""
    pytest.importorskip("asammdf")
    mf4, live_json = tmp_path / "swd.mf4", tmp_path / "live.json"
    assert cli.main(["simulate", "--algorithm", "yaw-rate", "--shadow", "lateral-force", "--amplitude", "270",
                     "--record", str(mf4), "--json", str(live_json)]) == 0
    out = capsys.readouterr().out
    assert f"to {mf4} (read back" in out and "verified" in out
    assert not Path(str(mf4) + recorder_mod.JOURNAL_SUFFIX).exists()     # converted, then removed
    side = json.loads(Path(str(mf4) + ".json").read_text())
    assert side["format"] == ".mf4" and side["verification"]["ok"], side["verification"]
    from asammdf import MDF
    mdf = MDF(str(mf4))                       # asammdf opens it as an MDF 4 bus log
    try:
        assert mdf.version.startswith("4.") and mdf.groups[0].channel_group.cycles_nr == side["frames_recorded"]
    finally:
        mdf.close()
    live = json.loads(live_json.read_text())
    res = compare_log(mf4, ("yaw-rate", "lateral-force"))
    assert res.rejected == 0 and res.log_problems == 0 and res.frames == side["frames_recorded"]
    lives = {"yaw-rate": {"count": live["interventions"], "episodes": live["intervention_episodes"]},
             "lateral-force": live["shadow_interventions"]["lateral-force"]}
    for name, want in lives.items():
        got = res.algorithms[name]
        assert got.interventions == want["count"] >= 1, name
        for a, b in zip(got.episodes, want["episodes"], strict=True):
            assert a["wheels"] == b["wheels"] and a["start"] == pytest.approx(b["start"], abs=1e-6)
            assert a["peak_pressure_bar"] == pytest.approx(b["peak_pressure_bar"], abs=1e-6)


def test_mf4_without_asammdf_is_refused_before_the_run(tmp_path, monkeypatch, capsys):
    import builtins
    real_import = builtins.__import__

    def no_asammdf(name, *a, **kw):
        if name == "asammdf" or name.startswith("asammdf."):
            raise ImportError("no asammdf")
        return real_import(name, *a, **kw)
    monkeypatch.setattr(builtins, "__import__", no_asammdf)
    assert cli.main(["simulate", "--record", str(tmp_path / "x.mf4")]) == 2
    err = capsys.readouterr().err.strip()
    assert "asammdf" in err and "rcp-gateway[mdf]" in err and "\n" not in err
    assert not list(tmp_path.iterdir())


def test_a_killed_mf4_recording_leaves_its_journal_readable(tmp_path):
    """MF4Writer writes the file only when it stops: SIGKILL would lose everything; the journal
    (candump, flushed every FLUSH_EVERY frames) keeps what was flushed, for compare and replay."""
    pytest.importorskip("asammdf")
    path = tmp_path / "killed.mf4"
    journal = Path(str(path) + recorder_mod.JOURNAL_SUFFIX)
    proc = subprocess.Popen([sys.executable, "-m", "rcp_gateway.cli.main", "simulate", "--record", str(path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and (not journal.exists() or journal.stat().st_size < 40_000):
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    proc.kill()
    proc.communicate(timeout=60)
    assert not path.exists()
    n = sum(1 for _ in read_log(journal))
    assert n >= 1000
    assert compare_log(journal, ("yaw-rate",)).frames == n


# -- run --record ----------------------------------------------------------------------------------------

class Feeder(threading.Thread):
    """Another node on the virtual bus: a turning car's sensor frames every 10 ms once the
    gateway's first 0x3A0 is seen, for `seconds`; counts what it sent and what came back."""

    def __init__(self, channel: str, seconds: float = 1.0, wait_for_gateway: bool = True):
        super().__init__(daemon=True)
        self.wait_for_gateway = wait_for_gateway
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.seconds = seconds
        self.sent: list[can.Message] = []
        self.from_gateway = 0
        self.error = None

    def run(self):
        try:
            scenario = Scenario(speed=25.0, steering_deg=20.0, yaw_rate_dps=40.0)
            deadline = time.monotonic() + (120 if self.wait_for_gateway else 0.5)
            while time.monotonic() < deadline:
                m = self.bus.recv(timeout=0.1)
                if m is not None and m.arbitration_id == 0x3A0:
                    break
            t0, k = time.monotonic(), 0
            while time.monotonic() - t0 < self.seconds:
                for msg in scenario.frames(k, time.time()):
                    self.bus.send(msg)
                    self.sent.append(msg)
                k += 1
                while time.monotonic() < t0 + 0.01 * k:
                    self.bus.recv(timeout=0.002)
        except Exception as err:  # noqa: BLE001 - reported by the test
            self.error = err


@pytest.mark.parametrize("ext", [".log", ".blf", ".mf4"])
def test_run_record_has_every_frame_received_and_sent(ext, tmp_path, capsys):
    if ext == ".mf4":
        pytest.importorskip("asammdf")
    channel = f"run-record-{uuid.uuid4().hex[:8]}"
    path, out_json = tmp_path / f"run{ext}", tmp_path / "run.json"
    feeder = Feeder(channel)
    feeder.start()
    try:
        rc = cli.main(["run", "-i", "virtual", "-c", channel, "--duration", "2.5", "--status-every", "0",
                       "--record", str(path), "--json", str(out_json)])
    finally:
        feeder.join(timeout=30)
        feeder.bus.shutdown()
    assert feeder.error is None and rc == 0, capsys.readouterr().err
    assert len(feeder.sent) > 300
    summary = json.loads(out_json.read_text())
    side = json.loads(Path(str(path) + ".json").read_text())
    assert side["verification"]["ok"], side["verification"]            # read back whole and in order
    assert side["configuration"]["command"] == "run" and side["configuration"]["interface"] == "virtual"
    frames = list(read_log(path))
    got_in = [m for m in frames if m.arbitration_id not in GATEWAY_IDS]
    got_out = [m for m in frames if m.arbitration_id in GATEWAY_IDS]
    # every frame the other node put on the bus, with its payload, and every frame the gateway sent
    assert [(m.arbitration_id, bytes(m.data)) for m in got_in] == \
        [(m.arbitration_id, bytes(m.data)) for m in feeder.sent]
    assert len(got_out) == summary["timing"]["frames_sent"] == side["configuration"]["frames_sent"]
    assert summary["record"]["frames"] == len(frames) == side["frames_recorded"]
    stamps = [m.timestamp for m in frames]
    assert stamps == sorted(stamps)
    # the sent frames' times are the wall clock's, as the received ones: within the run
    assert got_out[0].timestamp < got_in[0].timestamp + 5 and got_out[-1].timestamp > got_in[-1].timestamp - 5


def test_run_listen_only_record(tmp_path, capsys):
    channel = f"listen-record-{uuid.uuid4().hex[:8]}"
    path = tmp_path / "car.log"
    feeder = Feeder(channel, seconds=1.0, wait_for_gateway=False)   # listen-only sends nothing to wait for
    feeder.start()
    try:
        rc = cli.main(["run", "-i", "virtual", "-c", channel, "--listen-only", "--duration", "2.5",
                       "--status-every", "0", "--record", str(path)])
    finally:
        feeder.join(timeout=30)
        feeder.bus.shutdown()
    assert rc == 0, capsys.readouterr().err
    side = json.loads(Path(str(path) + ".json").read_text())
    assert side["verification"]["ok"] and side["configuration"]["listen_only"] is True
    assert side["configuration"]["frames_sent"] == 0
    assert side["configuration"]["frames_received"] == side["frames_recorded"] > 0


def test_run_record_refuses_an_existing_file_and_the_json_path(tmp_path, capsys):
    log = tmp_path / "a.log"
    log.write_text("")
    assert cli.main(["run", "-i", "virtual", "-c", "x", "--duration", "0.1", "--record", str(log)]) == 2
    assert "exists" in capsys.readouterr().err
    fresh = tmp_path / "b.log"
    assert cli.main(["run", "-i", "virtual", "-c", "x", "--duration", "0.1", "--record", str(fresh),
                     "--json", str(fresh) + ".json"]) == 2
    assert "--json" in capsys.readouterr().err and not fresh.exists()


def test_run_record_sigterm_closes_the_recording(tmp_path):
    """`run` without --duration ends on SIGTERM: the recording and its sidecar are complete."""
    path = tmp_path / "term.log"
    proc = subprocess.Popen([sys.executable, "-m", "rcp_gateway.cli.main", "run", "-i", "virtual", "-c", "term",
                             "--status-every", "0", "--record", str(path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not path.exists() or path.stat().st_size < 20_000):
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    side = json.loads(Path(str(path) + ".json").read_text())
    assert side["verification"]["ok"] and side["frames_recorded"] == side["configuration"]["frames_sent"] > 100


def test_live_tap_logs_received_frames_as_received_whatever_the_transport_marks(tmp_path):
    """SocketCAN marks a frame another process on the same host sent is_rx=False
    (MSG_DONTROUTE); the gateway received it, so the log says R (found in the vcan guest:
    every plant frame was logged T)."""
    from rcp_gateway.logs.reader import read_log
    from rcp_gateway.logs.recorder import LiveTap
    got = []
    tap = LiveTap(got.append, "vcan0")
    local = can.Message(timestamp=1.0, arbitration_id=0x2A1, data=bytes(8), is_rx=False, channel="vcan0")
    tap.on_received(local)
    tap.on_sent(can.Message(arbitration_id=0x3A0, data=bytes(8)))
    tap.close()
    assert local.is_rx is False                      # the bus's object is not changed
    by_id = {m.arbitration_id: m for m in got}
    assert by_id[0x2A1].is_rx is True and by_id[0x3A0].is_rx is False
    path = tmp_path / "d.log"
    with can.Logger(str(path)) as log:
        for m in got:
            log.on_message_received(m)
    assert {m.arbitration_id: m.is_rx for m in read_log(path)} == {0x2A1: True, 0x3A0: False}
