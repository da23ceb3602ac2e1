"""A fleet of logs: `rcp-gateway compare DIR_OR_GLOB... [--workers N | --scheduler ADDR]`.

Every log is compared on its own (`compare.compare_log`: a fresh gateway, the source reset),
so logs are independent tasks. They run through the sweeps' executor
(`studies.sweep.run_tasks`): in this process, on N local processes, or on the Dask cluster
at ADDR; results come back in the order of the paths, and the JSON equals a serial run's
apart from timing fields (`TIMING_KEYS`).

- All paths are expanded and checked before the first log is compared (`expand_paths`): a
  missing file, a directory without logs, a glob that matches nothing or an unknown format
  is one error naming every bad argument, and nothing runs.
- A log that cannot be compared (unreadable, python-can gives up on it, any exception in
  its comparison) becomes {"path", "error"} in `logs` and in `failed`; the other logs'
  results are kept.
- A task carries paths, not objects: each worker loads the signal map and the vehicle file
  itself once per process (a cluster worker may be another machine with the same files).
"""
from __future__ import annotations

import glob
from pathlib import Path
from typing import Sequence

from rcp_gateway.logs.reader import FORMATS, LogError, log_format

TIMING_KEYS = frozenset({"wall_s", "frames_per_s", "timing"})
_CACHE: dict = {}


def _is_log(path: Path) -> bool:
    try:
        log_format(path)
    except LogError:
        return False
    return True


def expand_paths(args: Sequence[str | Path]) -> list[Path]:
    """Files, directories (their logs, sorted, recursively) and globs -> the logs, in order,
    each once. ValueError naming every argument that gives no readable log."""
    out: list[Path] = []
    bad: list[str] = []
    for arg in args:
        s = str(arg)
        p = Path(s)
        if p.is_dir():
            found = sorted(f for f in p.rglob("*") if f.is_file() and _is_log(f))
            if not found:
                bad.append(f"{s}: a folder without logs ({', '.join(FORMATS)}, text formats also .gz)")
            out.extend(found)
        elif p.exists():
            if not p.is_file():
                bad.append(f"{s}: not a file")
                continue
            try:
                log_format(p)
            except LogError as err:
                bad.append(str(err))
                continue
            out.append(p)
        elif glob.has_magic(s):
            found = sorted(Path(f) for f in glob.glob(s, recursive=True) if Path(f).is_file() and _is_log(Path(f)))
            if not found:
                bad.append(f"{s}: matches no log")
            out.extend(found)
        else:
            try:
                log_format(p)
                bad.append(f"{s}: no such file")
            except LogError as err:
                bad.append(str(err))
    if bad:
        raise ValueError("; ".join(bad))
    seen: set = set()
    unique = []
    for p in out:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(p)
    return unique


def _source(map_file: str | None):
    if map_file is None:
        return None
    key = ("map", map_file)
    if key not in _CACHE:
        from rcp_gateway.inputs.signal_map import load_map
        _CACHE[key] = load_map(map_file)
    return _CACHE[key]


def _vehicle(vehicle_file: str | None):
    key = ("vehicle", vehicle_file)
    if key not in _CACHE:
        from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
        _CACHE[key] = (ControllerVehicleParams.from_toml(vehicle_file) if vehicle_file
                       else ControllerVehicleParams.from_toml())
    return _CACHE[key]


def compare_task(task: dict) -> dict:
    """One log -> its JSON entry, or {"path", "error"}. Never raises (a worker's exception
    would lose the log's identity)."""
    from rcp_gateway.lockstep.compare import compare_log
    path = task["path"]
    try:
        res = compare_log(path, task["algorithms"], rate_hz=task["rate_hz"],
                          source=_source(task.get("map")), vehicle=_vehicle(task.get("vehicle_file")),
                          source_channel=task.get("source_channel"), time_scale=task.get("time_scale"))
        return res.to_dict()
    except LogError as err:
        return {"path": path, "error": str(err)}
    except Exception as err:  # noqa: BLE001 - one bad log must not lose the others
        return {"path": path, "error": f"{type(err).__name__}: {err}"}


def compare_fleet(paths: Sequence[str | Path], algorithms: Sequence[str], *, rate_hz: float = 200.0,
                  map_file: str | Path | None = None, vehicle_file: str | Path | None = None,
                  workers: int = 1, scheduler: str | None = None, progress=None,
                  source_channel: str | None = None, time_scale: float | None = None) -> dict:
    """compare_logs over many logs, serially or in parallel; same result either way (apart
    from TIMING_KEYS). paths: already expanded (expand_paths). progress(done, total, entry).
    time_scale: every log's (None: each log's sidecar's, else 1)."""
    from rcp_gateway.studies.sweep import run_tasks
    from rcp_gateway.lockstep.compare import summarize
    from rcp_gateway.algorithms.registry import check_algorithm
    from rcp_gateway.runtime.gateway import GatewayConfig
    algorithms = tuple(dict.fromkeys(algorithms))
    for name in algorithms:     # checked here, not once per log in the workers
        check_algorithm(name)
    GatewayConfig(rate_hz=rate_hz)
    if time_scale is not None:
        from rcp_gateway.lockstep.compare import check_time_scale
        time_scale = check_time_scale(time_scale)
    map_file = None if map_file is None else str(Path(map_file).resolve())
    vehicle_file = None if vehicle_file is None else str(Path(vehicle_file).resolve())
    source = _source(map_file)            # loads (and validates) the map before any work
    tasks = [{"path": str(p), "algorithms": algorithms, "rate_hz": rate_hz, "map": map_file,
              "vehicle_file": vehicle_file, "source_channel": source_channel, "time_scale": time_scale}
             for p in paths]
    logs, info = run_tasks(tasks, compare_task, workers=workers, scheduler=scheduler, progress=progress)
    data = summarize(logs, algorithms, rate_hz, source)
    info["logs_per_min"] = 60.0 * len(logs) / info["wall_s"] if info["wall_s"] > 0 else None
    data["timing"] = info
    return data


def without_timing(data):
    """The JSON with every timing field removed (for comparing runs)."""
    if isinstance(data, dict):
        return {k: without_timing(v) for k, v in data.items() if k not in TIMING_KEYS}
    if isinstance(data, list):
        return [without_timing(v) for v in data]
    return data

