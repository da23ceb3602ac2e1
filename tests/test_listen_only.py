"""`rcp-gateway run --map --listen-only --shadow` (issue 19, 6), on python-can's virtual
bus in this process: a Ford log played in real time by a thread, the listen-only gateway in
the main thread (it installs signal handlers). The vcan suite does the same across processes
with `rcp-gateway replay` (tests/vcan/test_vcan_listen_only.py)."""
from __future__ import annotations

import json
import threading
import time

import can
import can.interfaces.virtual as can_virtual
import pytest

from rcp_gateway.maps import map_path
from rcp_gateway.runtime.coverage import status_of
from rcp_gateway.cli.main import main
from rcp_gateway.lockstep.compare import compare_logs
from rcp_gateway.lockstep.listen import listen_only
from rcp_gateway.logs.reader import read_log
from rcp_gateway.inputs.signal_map import load_map
from rcp_gateway.wire.bus import BusConfig

from test_signal_map import ford_dir

CLIP = "lane_keep_assist_on_green_lines.log"   # 2.9 s, no logger gap
ALGOS = ("yaw-rate", "lateral-force")


def _player(channel: str, path, delay: float, sent: list, seen: list):
    """Send the log's frames at their original spacing after `delay`; a second node listens,
    to see everything on the bus (the player's frames, and anything the gateway sent)."""
    msgs = [m for m in read_log(path)]

    def run():
        tx = can.Bus(interface="virtual", channel=channel)
        rx = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        # `delay` after the gateway opened its bus (its start-up can take longer than the delay)
        deadline = time.monotonic() + 60
        while len(can_virtual.channels.get(channel, ())) < 3 and time.monotonic() < deadline:
            time.sleep(0.005)
        time.sleep(delay)
        t0, m0 = time.monotonic(), msgs[0].timestamp
        for m in msgs:
            due = t0 + (m.timestamp - m0)
            while (d := due - time.monotonic()) > 0:
                time.sleep(min(d, 0.002))
            tx.send(can.Message(arbitration_id=m.arbitration_id, data=m.data, is_extended_id=m.is_extended_id))
            sent.append(m)
        time.sleep(0.3)
        while (got := rx.recv(timeout=0.0)) is not None:
            seen.append(got)
        tx.shutdown()
        rx.shutdown()

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th


def test_listen_only_gateway_on_a_live_bus_agrees_with_offline_compare():
    path = ford_dir() / CLIP
    sent, seen = [], []
    th = _player("rc-listen-1", path, 0.5, sent, seen)
    live = listen_only(BusConfig("virtual", "rc-listen-1"), ALGOS, source=load_map(map_path("ford_fusion_2017")),
                       duration=20.0, status_every=0, idle_exit=0.5, out=None)
    th.join(5.0)
    offline = compare_logs([path], ALGOS, source=load_map(map_path("ford_fusion_2017")))
    lv, off = live["logs"][0], offline["logs"][0]
    # transmitted nothing: a third node on the bus saw the player's frames only
    assert live["timing"]["frames_sent"] == 0 and len(seen) == len(sent)
    assert lv["frames"] == len(sent) == off["frames"]
    for name in ALGOS:
        a, b = lv["algorithms"][name], off["algorithms"][name]
        assert a["status"] == b["status"] or abs(a["coverage"] - b["coverage"]) < 0.05, name
        assert a["interventions"] == b["interventions"], name
        if b["coverage"] is not None:
            # the cycle grid is not aligned to the frames: a few cycles either way
            assert abs(a["coverage"] - b["coverage"]) < 0.05, (name, a["coverage"], b["coverage"])
            # a late wake-up skips cycles (Ratekeeper), it never adds any; this machine is shared
            assert 0.8 * b["cycles"] <= a["cycles"] <= b["cycles"] + 2, (a["cycles"], b["cycles"], live["timing"])
    assert lv["algorithms"]["lateral-force"]["status"] == "not applicable"
    t = live["timing"]
    print(f"\nlive {lv['algorithms']['yaw-rate']['cycles']} cycles, offline {off['algorithms']['yaw-rate']['cycles']}; "
          f"coverage {lv['algorithms']['yaw-rate']['coverage']:.4f} vs {off['algorithms']['yaw-rate']['coverage']:.4f}; "
          f"lateness p50/p99/max {t.get('lateness_p50_ms')}/{t.get('lateness_p99_ms')}/{t.get('lateness_max_ms')} ms, "
          f"overruns {t.get('overruns')}, decoded {lv['decoded']} vs {off['decoded']}")
    # Decoded counts per frame: every frame arrived (checked exactly above), so only a frame the
    # source emits on the log's own spacing could differ. Re-emission at exactly one cycle once
    # made it 370 vs 357 WHL_SPD (jitter decided); since REEMIT_AFTER_CYCLES it is 291 vs 291.
    for frame, n in off["decoded"].items():
        assert abs(lv["decoded"].get(frame, 0) - n) <= max(3, 0.02 * n), (frame, lv["decoded"], off["decoded"])
    assert lv["rejected"] == off["rejected"] == 0


def test_run_listen_only_command_line(tmp_path, capsys):
    sent, seen = [], []
    th = _player("rc-listen-2", ford_dir() / CLIP, 0.5, sent, seen)
    out = tmp_path / "live.json"
    code = main(["run", "--channel", "rc-listen-2", "--interface", "virtual", "--listen-only",
                 "--map", "ford_fusion_2017", "--shadow", "yaw-rate,lateral-force", "--status-every", "0",
                 "--idle-exit", "0.5", "--duration", "20", "--json", str(out)])
    th.join(5.0)
    assert code == 0
    data = json.loads(out.read_text())
    yr = data["logs"][0]["algorithms"]["yaw-rate"]
    # the player shares this process (and a loaded machine): late frames can cost coverage
    assert yr["interventions"] == 0 and 0.8 <= yr["coverage"] <= 1.0
    assert yr["status"] == status_of(yr["coverage"])
    assert data["listen_only"] is True and data["timing"]["frames_sent"] == 0
    printed = capsys.readouterr().out
    assert "coverage" in printed and "listen-only: 0 frames sent" in printed


@pytest.mark.parametrize("argv, fragment", [
    (["--map", "ford_fusion_2017"], "runs only --listen-only"),
    (["--listen-only", "--algorithm", "yaw-rate"], "give the algorithms to evaluate as --shadow"),
    (["--listen-only", "--shadow", "yaw-rate,bogus"], "unknown algorithm 'bogus'"),
    (["--listen-only", "--map", "no_such_car"], "no shipped signal map 'no_such_car'"),
])
def test_run_listen_only_errors_are_one_line(argv, fragment, capsys):
    try:
        code = main(["run", "--channel", "rc-listen-x", "--interface", "virtual", "--duration", "0.1", *argv])
    except SystemExit as exc:      # argparse's own (one-line) usage errors
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert fragment in err and "\n" not in err
