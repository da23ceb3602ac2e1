"""Throughput of `rcp-gateway compare` beside bare python-can reading + cantools decoding.

    python bench/bench_compare.py [--minutes 60] [--algorithms yaw-rate,lateral-force]

Builds a long candump log at the DBC's default rates (1250 frames/s: the plant's sensor
frames and the gateway's 0x3A0/0x3B0) by recording one lockstep Sine with Dwell (270 deg)
and tiling it with shifted timestamps. Then, in the same run, on the same file:

- bare: `can.LogReader` + `cantools` `Database.decode_message` of every frame;
- read_log alone: our tolerant reader handing out every frame (no decoding), for the share of
  compare that is reading;
- compare: `compare_log` (robust reading, our codec, the gateway at 200 Hz with the
  algorithms in shadow mode, intervention counting).

Both figures are frames of the log per wall second; the ratio compare / bare is the cost
of running the algorithms on top of decoding. Target: ratio >= 0.5.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import can  # noqa: E402
import cantools  # noqa: E402

from rcp_gateway.algorithms.vehicle import ControllerVehicleParams  # noqa: E402
from rcp_gateway.lockstep.compare import compare_log  # noqa: E402
from rcp_gateway.lockstep.simulate import simulate  # noqa: E402
from rcp_gateway.logs.reader import read_log  # noqa: E402
from rcp_gateway.wire.codec import default_dbc_path  # noqa: E402


def record_swd() -> tuple[list[can.Message], dict]:
    msgs: list[can.Message] = []
    run = simulate("sine-with-dwell", "yaw-rate", shadows=("lateral-force",),
                   maneuver_params={"amplitude_deg": 270.0}, bus_listeners=(msgs.append,))
    return msgs, {k: v["count"] for k, v in run.interventions.items()}


def write_tiled(path: str, msgs: list[can.Message], minutes: float, period: float = 0.005) -> tuple[int, int]:
    """candump lines; each tile shifted by the run's length rounded up to a cycle."""
    t0 = msgs[0].timestamp
    span = msgs[-1].timestamp - t0
    tile = (int(span / period) + 1) * period
    body = [(m.timestamp - t0, f" vcan0 {m.arbitration_id:03X}#{bytes(m.data).hex().upper()} R\n") for m in msgs]
    tiles = max(1, int(minutes * 60.0 / tile + 0.5))
    n = 0
    with open(path, "w") as f:
        for k in range(tiles):
            shift = k * tile
            f.writelines(f"({t + shift:.6f}){rest}" for t, rest in body)
            n += len(body)
    return n, tiles


def bare_decode(path: str) -> tuple[int, float]:
    db = cantools.database.load_file(str(default_dbc_path()))
    n = 0
    t0 = time.perf_counter()
    for msg in can.LogReader(path):
        try:
            db.decode_message(msg.arbitration_id, msg.data)
        except (KeyError, ValueError):
            pass
        n += 1
    return n, time.perf_counter() - t0


def read_only(path: str) -> tuple[int, float]:
    """Our tolerant reader alone (rcp_gateway.logs.reader.read_log), every frame handed out."""
    n = 0
    t0 = time.perf_counter()
    for _ in read_log(path):
        n += 1
    return n, time.perf_counter() - t0


def measure(minutes: float = 60.0, algorithms: tuple[str, ...] = ("yaw-rate", "lateral-force"),
            keep: str | None = None, out=None) -> dict:
    """Frames per wall second: bare reading + decoding, the compare pipeline without and with
    the algorithms, on the same tiled log. `out`: print the progress lines there."""
    say = (lambda text: print(text, file=out)) if out is not None else (lambda text: None)
    msgs, live = record_swd()
    with tempfile.TemporaryDirectory() as tmp:
        path = keep or os.path.join(tmp, "long.log")
        t0 = time.perf_counter()
        frames, tiles = write_tiled(path, msgs, minutes)
        say(f"log: {frames} frames, {tiles} x Sine with Dwell, {minutes:g} min of bus traffic, "
            f"{os.path.getsize(path) / 1e6:.0f} MB candump ({time.perf_counter() - t0:.1f} s to write)")
        vehicle = ControllerVehicleParams.from_toml()
        one = os.path.join(tmp, "one.log")
        write_tiled(one, msgs, 0.0)
        compare_log(one, algorithms, vehicle=vehicle)          # warm-up: imports, first solves
        n_bare, wall_bare = bare_decode(path)
        n_read, wall_read = read_only(path)
        pipeline = compare_log(path, ("none",), vehicle=vehicle)
        result = compare_log(path, algorithms, vehicle=vehicle)
    return {"frames": frames, "tiles": tiles, "minutes": minutes, "algorithms": algorithms,
            "bare_fps": n_bare / wall_bare, "bare_wall_s": wall_bare,
            "read_fps": n_read / wall_read, "read_wall_s": wall_read,
            "pipeline_fps": pipeline.frames / pipeline.wall_s, "pipeline_wall_s": pipeline.wall_s,
            "compare_fps": result.frames / result.wall_s, "compare_wall_s": result.wall_s,
            "cycles": result.cycles, "real_time_factor": result.duration_s / result.wall_s,
            "algorithm_us_per_cycle": (result.wall_s - pipeline.wall_s) / result.cycles / len(algorithms) * 1e6,
            "interventions": {k: a.interventions for k, a in result.algorithms.items()}, "live": live,
            "rejected_by_reason": result.rejected_by_reason if result.rejected else {},
            "log_problems_by_kind": result.log_problems_by_kind if result.log_problems else {}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="length of the log (default: %(default)s)")
    ap.add_argument("--algorithms", default="yaw-rate,lateral-force")
    ap.add_argument("--keep", help="write the log here and keep it (default: a temporary file)")
    args = ap.parse_args()
    algorithms = tuple(args.algorithms.split(","))
    r = measure(args.minutes, algorithms, args.keep, out=sys.stdout)
    bare, pipe, comp = r["bare_fps"], r["pipeline_fps"], r["compare_fps"]
    print(f"  bare python-can LogReader + cantools decode_message: {bare:9.0f} frames/s "
          f"({r['bare_wall_s']:.1f} s)")
    print(f"  read_log alone (our tolerant reader, no decoding): {r['read_fps']:9.0f} frames/s "
          f"({r['read_wall_s']:.1f} s), ratio {r['read_fps'] / bare:.2f}")
    print(f"  compare, algorithm 'none' (reading, codec, schedule, snapshot): {pipe:9.0f} frames/s "
          f"({r['pipeline_wall_s']:.1f} s), ratio {pipe / bare:.2f}")
    print(f"  rcp-gateway compare ({', '.join(algorithms)}, {r['cycles']} cycles at 200 Hz): "
          f"{comp:9.0f} frames/s ({r['compare_wall_s']:.1f} s, {r['real_time_factor']:.0f}x real time)")
    print(f"  ratio compare / bare: {comp / bare:.2f} (target >= 0.5); the algorithms cost "
          f"{r['algorithm_us_per_cycle']:.0f} us per cycle each on average")
    print(f"  interventions: {r['interventions']} (live run, one tile: {r['live']}; tiles: {r['tiles']}; the tile seams "
          f"are steps in speed and steering, so counts need not be tiles x live)")
    if r["rejected_by_reason"] or r["log_problems_by_kind"]:
        print(f"  rejected {r['rejected_by_reason']}, log problems {r['log_problems_by_kind']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
