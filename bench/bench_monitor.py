"""Does `rcp-gateway monitor` reach the gateway's loop? The gateway's own lateness figures
(its `run --json` timing: lateness p50/p99/max, overruns) with and without a monitor
attached, gateway, plant and monitor each in its own process on udp_multicast.

    python bench/bench_monitor.py [--pairs 2] [--seconds 20] [--mode plain|tui] [--cpu-priority idle|low|normal]

Each pair runs the same closed loop twice (gateway `run` for --seconds, the plant's Sine
with Dwell 270 deg, both at --time-scale): once alone, once with the monitor listening on
the same group, in alternating order (A B, B A, ...), so a drift of the machine's load
between runs shows as a spread, not as an effect. mode tui runs the textual app headless
(every widget laid out and drawn at its refresh rate, no terminal), plain the text mode.
The baseline is the same-run gateway without the monitor (bench/README: ratios to a
same-run baseline); nothing here is asserted.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def one_run(with_monitor: bool, seconds: float, time_scale: float, mode: str, tmp: Path,
            priority: str = "idle") -> dict:
    rnd = random.Random(time.monotonic_ns())
    group, port = f"239.74.{rnd.randint(1, 254)}.{rnd.randint(1, 254)}", rnd.randint(40_000, 60_000)
    bus = ["--interface", "udp_multicast", "--channel", group, "--bus-kwargs", f"port={port}"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env["PYTHONPATH"] = str(ROOT)
    py = [sys.executable, "-m"]
    gw_json = tmp / f"gw-{int(with_monitor)}-{time.monotonic_ns()}.json"
    gateway = subprocess.Popen(py + ["rcp_gateway.cli.main", "run", *bus, "--algorithm", "yaw-rate",
                                     "--duration", str(seconds), "--time-scale", str(time_scale),
                                     "--status-every", "0", "--json", str(gw_json)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env)
    monitor = None
    if with_monitor:
        extra = ["--plain", "--status-every", "1"] if mode == "plain" else ["--headless", "--refresh-hz", "5"]
        extra += ["--cpu-priority", priority]
        monitor = subprocess.Popen(py + ["rcp_gateway.cli.main", "monitor", *bus, *extra,
                                         "--duration", str(seconds * time_scale + 30)],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env)
    plant = subprocess.Popen(py + ["sim_plant.cli", "run", *bus, "--maneuver", "sine-with-dwell", "--amplitude-deg",
                                   "270", "--time-scale", str(time_scale), "--wait-for-gateway", "60"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT, env=env)
    _, g_err = gateway.communicate(timeout=seconds * time_scale + 180)
    plant.kill()
    plant.wait()
    monitor_cpu_s = None
    if monitor is not None:
        monitor_cpu_s = _cpu_seconds(monitor.pid)
        monitor.terminate()
        monitor.communicate(timeout=30)
    if gateway.returncode != 0:
        raise RuntimeError(f"gateway failed: {g_err.strip().splitlines()[-1:]}")
    t = json.loads(gw_json.read_text())["timing"]
    return {**{k: t.get(k) for k in ("lateness_p50_ms", "lateness_p99_ms", "lateness_max_ms", "overruns", "cycles",
                                     "frames_received", "compute_p50_ms")}, "monitor_cpu_s": monitor_cpu_s}


def _cpu_seconds(pid: int) -> float | None:
    """user + system CPU time of a process so far (/proc/PID/stat), s."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def measure(pairs: int = 2, seconds: float = 20.0, time_scale: float = 1.0, mode: str = "tui",
            priority: str = "idle") -> dict:
    runs = {"without": [], "with": []}
    with tempfile.TemporaryDirectory() as d:
        for i in range(pairs):
            order = (False, True) if i % 2 == 0 else (True, False)
            for with_monitor in order:
                r = one_run(with_monitor, seconds, time_scale, mode, Path(d), priority)
                runs["with" if with_monitor else "without"].append(r)
                print(f"  {'with' if with_monitor else 'without':>7} monitor: lateness p50/p99/max "
                      f"{r['lateness_p50_ms']:.3f}/{r['lateness_p99_ms']:.3f}/{r['lateness_max_ms']:.2f} ms, "
                      f"overruns {r['overruns']}, cycles {r['cycles']}, rx {r['frames_received']}"
                      + (f", monitor CPU {r['monitor_cpu_s']:.1f} s" if r["monitor_cpu_s"] is not None else ""),
                      flush=True)
    summary = {k: {f: statistics.median(r[f] for r in v) for f in ("lateness_p50_ms", "lateness_p99_ms",
                                                                   "lateness_max_ms", "overruns")}
               for k, v in runs.items()}
    return {"pairs": pairs, "seconds": seconds, "time_scale": time_scale, "mode": mode, "priority": priority,
            "runs": runs,
            "median": summary, "loadavg": os.getloadavg()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--pairs", type=int, default=2)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--time-scale", type=float, default=1.0)
    p.add_argument("--mode", choices=("tui", "plain"), default="tui")
    p.add_argument("--cpu-priority", choices=("idle", "low", "normal"), default="idle",
                   help="the monitor's --cpu-priority (default idle, the command's default)")
    p.add_argument("--json", type=Path)
    a = p.parse_args()
    res = measure(a.pairs, a.seconds, a.time_scale, a.mode, a.cpu_priority)
    for k, v in res["median"].items():
        print(f"{k:>7} monitor (median of {a.pairs}): lateness p50 {v['lateness_p50_ms']:.3f} ms, "
              f"p99 {v['lateness_p99_ms']:.3f} ms, max {v['lateness_max_ms']:.2f} ms, overruns {v['overruns']}")
    w, wo = res["median"]["with"], res["median"]["without"]
    print(f"ratio with/without: p50 {w['lateness_p50_ms'] / wo['lateness_p50_ms']:.2f}, "
          f"p99 {w['lateness_p99_ms'] / wo['lateness_p99_ms']:.2f} (load average {res['loadavg'][0]:.1f})")
    if a.json:
        a.json.write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
