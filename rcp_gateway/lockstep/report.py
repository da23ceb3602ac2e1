"""Tables and plots of closed-loop runs, with the thesis' numbers beside ours."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rcp_gateway.evaluation.text import number, plural

from rcp_gateway.algorithms.registry import ALGORITHMS
from rcp_gateway.runtime.coverage import COVERED_THRESHOLD, format_count, format_safe_state
from rcp_gateway.wire.codec import WHEELS

DEMO_ALGORITHMS = ALGORITHMS      # the demo runs every algorithm of the registry


def _fmt(v, spec=".2f") -> str:
    if v is None:
        return "-"
    if isinstance(v, str):
        return v
    if isinstance(v, bool):
        return "pass" if v else "FAIL"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return number(float(v), spec)


def _rows(result) -> list[tuple[str, object]]:
    d = result.to_dict()
    fm = d.get("fmvss126") or {}
    bi = d["evaluation"].get("brake_input", {})
    return [
        ("FMVSS 126 lateral displacement @BOS+1.07 s [m] (>= 1.83)", fm.get("lateral_displacement_m")),
        ("FMVSS 126 yaw rate ratio @COS+1.00 s [%] (< 35)", fm.get("yaw_rate_ratio_1_00")),
        ("FMVSS 126 yaw rate ratio @COS+1.75 s [%] (< 20)", fm.get("yaw_rate_ratio_1_75")),
        ("FMVSS 126 verdict", fm.get("pass")),
        ("ESC interventions (episodes)", _count(d["interventions"], d.get("status"))),
        ("controller activations", _count(d["intervention_counts"]["activations"], d.get("status"))),
        ("pressure build-up/release cycles (4 wheels)",
         _count(d["intervention_counts"]["pressure_cycles"], d.get("status"))),
        ("peak yaw rate, first half sine [deg/s]", d["peak_yaw_rate_dps"]),
        ("path departure distance [m]", d["path_departure_m"]),
        ("body departure, farthest corner [m]", d["evaluation"].get("thesis_indexes", {}).get("body_departure_m")),
        ("yaw angle [deg]", d["yaw_angle_deg"]),
        ("total brake input [bar s]", bi.get("total_bar_s")),
    ]


def _count(count, status):
    """A count is clean only when covered (runtime.coverage); else its status goes with it."""
    return count if status in (None, "covered") else f"{count} {status}"


def format_run(result) -> str:
    lines = [f"{result.maneuver} {result.maneuver_params or ''} algorithm={result.algorithm} seed={result.seed}"]
    for label, v in _rows(result):
        lines.append(f"  {label:<58} {_fmt(v):>8}")
    for name, iv in result.interventions.items():
        cov = {"coverage": iv.get("coverage"), "status": iv.get("status"), "threshold": COVERED_THRESHOLD,
               "safe_state_s": iv.get("safe_state_s", {})}
        role = "active" if name == result.algorithm else "shadow"
        if name != result.algorithm:
            c = iv["counts"]
            lines.append(f"  shadow {name}: {format_count(iv['count'], cov if cov['status'] else None)} "
                         f"episode{'' if iv['count'] == 1 else 's'}, {plural(c['activations'], 'activation')}, "
                         f"{plural(c['pressure_cycles'], 'pressure cycle')}")
        if cov["status"] and name != "none":
            lines.append(f"  {role} {name}: coverage {100.0 * cov['coverage']:.1f} % of cycles ({cov['status']})"
                         + (f"; safe state: {format_safe_state(cov)}" if cov["safe_state_s"] else ""))
    t = result.timing
    lines.append(f"  lockstep: {t['simulated_s']:.1f} s simulated in {t['wall_s']:.2f} s wall "
                 f"({t['real_time_factor']:.1f}x real time), gateway compute p50 {t['compute_p50_ms']:.3f} ms, "
                 f"frames rx/tx/rejected {t['frames_received']}/{t['frames_sent']}/{t['frames_rejected']}")
    return "\n".join(lines)


def format_beside_thesis(results: dict, thesis: dict | None = None) -> str:
    """Our runs side by side, each with the thesis' number for the same quantity where it has one."""
    from rcp_gateway.evaluation.thesis import THESIS_RESULTS
    thesis = THESIS_RESULTS if thesis is None else thesis
    names = list(results)
    header1 = f"{'':<58}" + "".join(f"{n:>22}" for n in names)
    header = f"{'quantity':<58}" + "".join(f"{'ours':>13}{'thesis':>9}" for n in names)
    lines = [header1, header, "-" * len(header)]
    per_alg = {n: _rows(r) for n, r in results.items()}
    for i, (label, _) in enumerate(per_alg[names[0]]):
        cells = ""
        for n in names:
            cells += f"{_fmt(per_alg[n][i][1]):>13}{_fmt(thesis_value(thesis, label, n)):>9}"
        lines.append(f"{label:<58}{cells}")
    return "\n".join(lines)


def thesis_value(thesis: dict, label: str, algorithm: str):
    """The thesis' figure for a row label, or None where the thesis has none."""
    key = {
        "FMVSS 126 lateral displacement": "lateral_displacement_m",
        "FMVSS 126 yaw rate ratio @COS+1.00": "yaw_rate_ratio_1_00",
        "FMVSS 126 yaw rate ratio @COS+1.75": "yaw_rate_ratio_1_75",
        "ESC interventions": "interventions",
        "peak yaw rate": "peak_yaw_rate_dps",
        "path departure": "path_departure_m",
        "yaw angle": "yaw_angle_deg",
        "total brake input": "total_brake_input",
        "FMVSS 126 verdict": "pass",
    }
    for prefix, k in key.items():
        if label.startswith(prefix):
            return thesis.get(algorithm, {}).get(k)
    return None


def plot_runs(results: dict, path: Path, title: str | None = None) -> Path:
    """The time histories of runs of one maneuver (rcp_gateway.lockstep.run_plots)."""
    from rcp_gateway.lockstep.run_plots import plot_runs as _plot, run_title
    if title is None:
        r = next(iter(results.values()))
        vehicle = r.inputs.get("vehicle")
        title = run_title(r.maneuver, r.maneuver_params, r.seed, vehicle, vehicle_recorded=vehicle is not None,
                          inputs=r.inputs)
    return _plot(results, path, title)


DEMO_AMPLITUDES = ("6.5x", "270")   # FMVSS 126's amplitude on this car, and the thesis' 270 deg


def demo(out_dir: Path = Path("out"), amplitudes=DEMO_AMPLITUDES, seed: int = 0, plot: bool = True,
         vehicle: str = "suv-thesis") -> dict:
    """Every algorithm in the Sine with Dwell at each amplitude (sim_plant.maneuver_args
    spelling: '270' deg or '6.5x' delta(0.3 g)). demo.json: {label: {algorithm: run JSON}};
    demo.png (and demo-<label>.png for further amplitudes) the time histories."""
    from rcp_gateway.lockstep.simulate import simulate
    from sim_plant.maneuver_args import describe_amplitude, resolve_amplitude
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    every, summary = {}, {}
    for k, spec in enumerate(amplitudes):
        amp = resolve_amplitude(spec, vehicle)
        results = {name: simulate("sine-with-dwell", name, seed=seed, vehicle=vehicle,
                                  maneuver_params={"amplitude_deg": amp["amplitude_deg"]})
                   for name in DEMO_ALGORITHMS}
        print(f"Sine with Dwell {describe_amplitude(amp)} at 80 km/h, lockstep closed loop, seed {seed}\n")
        print(format_beside_thesis(results))
        total_wall = sum(r.timing["wall_s"] for r in results.values())
        print(f"\n{len(results)} runs of {results['none'].timing['simulated_s']:.1f} s simulated in "
              f"{total_wall:.1f} s wall\n")
        label = str(spec)
        every[label] = results
        summary[label] = {"amplitude": amp, **{n: r.to_dict() for n, r in results.items()}}
        if plot:
            name = "demo.png" if k == 0 else f"demo-{label}.png"
            from rcp_gateway.lockstep.run_plots import run_title
            title = run_title("sine-with-dwell", {"amplitude_deg": amp["amplitude_deg"]}, seed, vehicle)
            if "factor" in amp:
                title += f"\n({describe_amplitude(amp)})"
            print(f"wrote {plot_runs(results, out_dir / name, title + '; lockstep closed loop')}")
    (out_dir / "demo.json").write_text(json.dumps(summary, indent=2, sort_keys=True, default=float) + "\n")
    print(f"wrote {out_dir / 'demo.json'}")
    return every
