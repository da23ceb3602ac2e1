"""The monitor's view in words and numbers, in the field's units: shared by the terminal app
(rcp_gateway/monitor/app.py) and the plain-text mode (`monitor --plain`)."""
from __future__ import annotations

import math

from rcp_gateway.monitor.state import MonitorView, Value
from rcp_gateway.wire.ids import WHEELS

DEG = 180.0 / math.pi


def fmt(v: Value, scale: float = 1.0, digits: int = 1, unit: str = "") -> str:
    """`12.3 deg/s`, `12.3 deg/s (stale)`, `absent`, `invalid`."""
    if v.value is None:
        return v.state if v.state != "ok" else "absent"
    x = v.value * scale
    text = f"{0.0 if abs(x) < 0.5 * 10 ** -digits else x:.{digits}f}" + (f" {unit}" if unit else "")
    return text if v.ok else f"{text} ({v.state})"


def vehicle_lines(view: MonitorView) -> list[tuple[str, str]]:
    err = ""
    if view.yaw_rate.value is not None and view.yaw_rate_ref.value is not None:
        err = f"{(view.yaw_rate.value - view.yaw_rate_ref.value) * DEG:+.1f} deg/s"
    return [
        ("yaw rate", fmt(view.yaw_rate, DEG, 1, "deg/s")),
        ("yaw rate reference", fmt(view.yaw_rate_ref, DEG, 1, "deg/s")
         + (" (no GW_Reference 0x3B1)" if view.yaw_rate_ref.state == "absent" else "")),
        ("yaw rate - reference", err or "-"),
        ("sideslip (INS)", fmt(view.sideslip, DEG, 2, "deg")),
        ("sideslip estimate (GW)", fmt(view.sideslip_estimate, DEG, 2, "deg")
         + (" (no GW_Reference 0x3B1)" if view.sideslip_estimate.state == "absent" else "")),
        ("speed (INS)", fmt(view.speed, 3.6, 1, "km/h")),
        ("speed estimate (GW)", fmt(view.speed_estimate, 3.6, 1, "km/h")
         + (" (no GW_Reference 0x3B1)" if view.speed_estimate.state == "absent" else "")),
        ("steering wheel", fmt(view.steering_wheel_angle, DEG, 1, "deg")),
        ("lateral accel", fmt(view.lateral_accel, 1.0, 2, "m/s2")),
    ]


def gateway_lines(view: MonitorView) -> list[tuple[str, str]]:
    if view.esc_active is None:
        state = "no status frame (0x3B0) seen"
    else:
        state = ("INTERVENING" if view.esc_active else "idle") + \
            ("" if view.status_state == "ok" else f" (status {view.status_state})")
    late = "-" if view.lateness_ms is None else (
        f"{view.lateness_ms:.1f} ms (p99 {view.lateness_p99_ms:.1f}, max {view.lateness_max_ms:.1f})")
    return [
        ("algorithm", view.algorithm or "-"),
        ("control mode", view.control_mode or "no command (0x3A0) seen"),
        ("ESC", state),
        # GW_EscActive 0 -> 1 edges: the flag's activations, not compare's intervention count
        ("ESC activations", f"{view.interventions} ({view.intervention_frames} status frames active)"),
        ("steer state", view.steer_state or "-"),
        ("faults", ", ".join(f.removeprefix("fault_") for f in view.faults) or "none"),
        ("faults seen", ", ".join(f"{k.removeprefix('fault_')} x{n}" for k, n in sorted(view.faults_seen.items()))
         or "none"),
        ("loop lateness", late),
        ("status frames missed", str(view.status_missed)),
        ("frames", f"{view.frames_total} (rejected {sum(view.rejected.values())}"
                   + "".join(f", {k} {n}" for k, n in sorted(view.rejected.items())) + ")"),
    ]


def wheel_rows(view: MonitorView) -> list[tuple[str, str, str, str, str]]:
    """(wheel, target bar, measured bar, motor target N m, motor N m)."""
    return [(w.upper(), fmt(t, 1.0, 1), fmt(m, 1.0, 1), fmt(mt, 1.0, 1), fmt(mm, 1.0, 1))
            for w, t, m, mt, mm in zip(WHEELS, view.target_pressure_bar, view.measured_pressure_bar,
                                       view.motor_target_torque, view.motor_torque)]


def frame_rows(view: MonitorView) -> list[tuple[str, ...]]:
    """(id, name, count, rate, expected, age, state, rejected)."""
    out = []
    for r in view.frames:
        out.append((f"0x{r.frame_id:03X}", r.name, str(r.count), f"{r.rate_hz:.1f}",
                    "-" if r.expected_hz is None else f"{r.expected_hz:.0f}",
                    "-" if r.age_s is None else f"{r.age_s * 1e3:.0f} ms", r.state,
                    str(r.rejected) + ("" if not r.rejected else
                                       " (" + ", ".join(f"{k} {n}" for k, n in sorted(r.rejected_by_reason.items())) + ")")))
    return out


def format_view(view: MonitorView, title: str = "") -> str:
    """The whole view as text (`monitor --plain`)."""
    lines = [f"== {title} t={view.now:.3f} s" if title else f"== t={view.now:.3f} s"]
    for k, v in vehicle_lines(view) + gateway_lines(view):
        lines.append(f"{k:<24}{v}")
    lines.append(f"{'wheel':<6}{'target bar':>16}{'measured bar':>16}{'motor tgt Nm':>16}{'motor Nm':>16}")
    for row in wheel_rows(view):
        lines.append(f"{row[0]:<6}" + "".join(f"{c:>16}" for c in row[1:]))
    lines.append(f"{'id':<7}{'frame':<24}{'count':>8}{'rate Hz':>9}{'DBC Hz':>8}{'age':>10}  {'state':<8}rejected")
    for r in frame_rows(view):
        lines.append(f"{r[0]:<7}{r[1]:<24}{r[2]:>8}{r[3]:>9}{r[4]:>8}{r[5]:>10}  {r[6]:<8}{r[7]}")
    return "\n".join(lines)
