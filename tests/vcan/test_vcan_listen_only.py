"""A production car's log replayed onto vcan0, answered by a live listen-only gateway
(issue 19, 6): `rcp-gateway replay` a Ford Fusion clip while `rcp-gateway run --map
ford_fusion_2017 --listen-only --shadow yaw-rate,lateral-force` decodes it in real time, and
its counts and coverage equal the offline `compare` of the same clip within what real-time
scheduling changes (tools/listen.py, docs/signal-maps.md: a cycle grid not aligned to the
frames, and cycles skipped after a late wake-up, shift input ages by up to a period).

Both processes run slowed by TIME_SCALE (the guest emulates its CPU): the replay at speed
1/TIME_SCALE, the gateway's clock by the same factor, so the gateway sees the clip's own
timing. The gateway transmits nothing: candump sees the replayed frames only.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rcp_gateway.maps import map_path
from rcp_gateway.lockstep.compare import compare_logs
from rcp_gateway.inputs.signal_map import load_map
from rcp_gateway.wire.own_frames import gateway_output_ids
from vcan_processes import STARTUP_S, TIME_SCALE, print_logs, start, stop

FORD_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real-logs" / "ford-fusion-2017"
CLIP = "lane_keep_assist_on_green_lines.log"     # 2.9 s, 5751 frames, no logger gap
ALGOS = ("yaw-rate", "lateral-force")
COVERAGE_TOL = 0.05        # measured in the guest: see the printed figures
IDLE_EXIT_S = 10.0         # wall seconds without a frame: the replay is over


def _wait_for(path: Path, text: str, proc, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return
        if proc.poll() is not None:
            return
        time.sleep(0.5)


def test_listen_only_gateway_agrees_with_offline_compare_on_a_replayed_ford_log(
        tmp_path, vcan_channel, candump, record_property):
    clip = FORD_DIR / CLIP
    if not clip.is_file():
        pytest.fail(f"Ford Fusion logs not found at {FORD_DIR}")
    dump = candump()
    gw_json, gw_log, rp_log, rp_json = (tmp_path / n for n in ("live.json", "gateway.txt", "replay.txt", "replay.json"))
    gateway = start("rcp_gateway.cli.main", [
        "run", "--channel", vcan_channel, "--listen-only", "--map", "ford_fusion_2017",
        "--shadow", ",".join(ALGOS), "--time-scale", str(TIME_SCALE), "--status-every", "2",
        "--idle-exit", str(IDLE_EXIT_S), "--json", str(gw_json)], gw_log)
    replay = None
    try:
        _wait_for(gw_log, "cycles=", gateway, STARTUP_S)        # the loop runs: its first status line
        assert gateway.poll() is None, "the listen-only gateway ended before the replay"
        replay = subprocess.Popen([sys.executable, "-u", "-m", "rcp_gateway.cli.main", "replay", str(clip),
                                   "--channel", vcan_channel, "--speed", str(1.0 / TIME_SCALE),
                                   "--json", str(rp_json)],
                                  stdout=open(rp_log, "w"), stderr=subprocess.STDOUT)
        replay_rc = replay.wait(timeout=STARTUP_S + 3.0 * TIME_SCALE + 60)
        gateway_rc = gateway.wait(timeout=IDLE_EXIT_S + 120)
    finally:
        stop(replay)
        stop(gateway)
        print_logs(gw_log, rp_log)
    assert replay_rc == 0 and gateway_rc == 0
    live = json.loads(gw_json.read_text())
    offline = compare_logs([clip], ALGOS, source=load_map(map_path("ford_fusion_2017")))
    lv, off = live["logs"][0], offline["logs"][0]
    figures = (f"time scale {TIME_SCALE:g}; frames live {lv['frames']} / log {off['frames']}; cycles live "
               f"{lv['algorithms']['yaw-rate']['cycles']} / offline {off['algorithms']['yaw-rate']['cycles']}; "
               f"yaw-rate coverage live {lv['algorithms']['yaw-rate']['coverage']:.4f} / offline "
               f"{off['algorithms']['yaw-rate']['coverage']:.4f}; decoded live {lv['decoded']} / offline "
               f"{off['decoded']}; gateway timing {json.dumps(live['timing'])}")
    print(figures)
    record_property("figures", figures)
    assert live["listen_only"] and live["timing"]["frames_sent"] == 0
    assert lv["frames"] == off["frames"]                      # every replayed frame arrived
    for name in ALGOS:
        a, b = lv["algorithms"][name], off["algorithms"][name]
        assert a["interventions"] == b["interventions"], name
        assert a["status"] == b["status"], (name, a["coverage"], b["coverage"])
        if b["coverage"] is not None:
            assert abs(a["coverage"] - b["coverage"]) <= COVERAGE_TOL, (name, a["coverage"], b["coverage"])
    # nothing but the replay on the bus: the gateway sent no frame (no 0x3A0, no status)
    frames = dump.frames(10**6, timeout=3.0)
    assert len(frames) == off["frames"]
    assert not [f for f in frames if f[0] in gateway_output_ids()]
