"""The XCP bits of the command line: `rcp-gateway a2l`, the `--xcp*` options of `run`
(cli/live.py), and the XCP rows of `rcp-gateway bus-budget --xcp-odts N`."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rcp_gateway.wire.ids import parse_id
from rcp_gateway.xcp.service import XcpConfig


def _can_id(text: str) -> int:
    try:
        return parse_id(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def add_xcp_id_args(p: argparse.ArgumentParser) -> None:
    d = XcpConfig()
    p.add_argument("--xcp-cmd-id", type=_can_id, default=d.cmd_id, metavar="ID",
                   help="CAN ID master -> slave (default: 0x%(default)X)")
    p.add_argument("--xcp-res-id", type=_can_id, default=d.res_id, metavar="ID",
                   help="CAN ID slave -> master, responses and DAQ (default: 0x%(default)X)")
    p.add_argument("--xcp-extended-id", action="store_true", help="29-bit XCP CAN IDs")


def add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--xcp", action="store_true",
                   help="serve XCP on CAN (calibration and DAQ measurement; docs/calibration.md)")
    add_xcp_id_args(p)
    p.add_argument("--xcp-idle-timeout", type=float, metavar="S",
                   help="drop the XCP session after S s without a command (default: never)")
    p.add_argument("--xcp-max-odt", type=int, metavar="N",
                   help="DAQ frames per cycle at most (default: the most that keep the bus's worst case "
                        "within the 60 %% budget at --rate-hz, 2 at 200 Hz; rcp-gateway bus-budget --xcp-odts N)")


def xcp_bus_load(odts_per_cycle: int, rate_hz: float, bitrate: int | None = None,
                 motors: bool = False) -> float:
    """Worst-case bus load (fraction of the bitrate) of the DBC's frames plus an XCP session
    of `odts_per_cycle` DAQ frames per cycle (budget_rows). motors: the car has electric
    machines, so the bus also carries 0x3A1 (the gateway's torque targets) and 0x120."""
    from rcp_gateway.wire.budget import bus_budget
    from rcp_gateway.wire.bus import BITRATE_DEFAULT
    from rcp_gateway.wire.codec import Codec
    rows = bus_budget(Codec(), motors=motors) + budget_rows(odts_per_cycle, rate_hz,
                                                           XcpConfig(max_odt=max(odts_per_cycle, 1)))
    return sum(r.bits_per_s for r in rows) / (bitrate or BITRATE_DEFAULT)


def budget_max_odt(rate_hz: float, bitrate: int | None = None, config: XcpConfig = XcpConfig(),
                   motors: bool = False) -> int:
    """The most DAQ frames per cycle (0..the slave's max_odt) that keep the bus within the
    bus budget's ceiling at `rate_hz` (xcp_bus_load; motors: with the machines' frames)."""
    from rcp_gateway.wire.budget import LOAD_LIMIT
    fits = [n for n in range(config.max_odt + 1) if xcp_bus_load(n, rate_hz, bitrate, motors) <= LOAD_LIMIT]
    return max(fits, default=0)


def _has_motors(args) -> bool:
    """The run's car has electric machines (its vehicle file's [motors]): the gateway then
    sends 0x3A1 every cycle and the plant 0x120, both in the bus budget."""
    from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
    path = getattr(args, "vehicle_file", None)
    if path is None and getattr(args, "vehicle", None) is not None:
        from sim_plant.params import load_vehicle
        path = load_vehicle(args.vehicle).source
    return ControllerVehicleParams.from_toml(path).has_motors


def config_from_args(args, warn=lambda line: print(line, file=sys.stderr)) -> XcpConfig | None:
    """The XcpConfig of `run`'s options, or None without --xcp. Raises ValueError (one line).
    Without --xcp-max-odt the DAQ frames per cycle are capped by the bus budget; a larger
    explicit value is allowed (a bench bus may have room) with one line saying the load."""
    if not getattr(args, "xcp", True):
        return None
    rate_hz = getattr(args, "rate_hz", 200.0)
    motors = _has_motors(args)
    allowed = budget_max_odt(rate_hz, motors=motors)
    max_odt = getattr(args, "xcp_max_odt", None)
    if max_odt is None:
        max_odt = max(allowed, 1)
        if allowed < 1:
            warn(f"XCP: even 1 DAQ frame per cycle at {rate_hz:g} Hz puts the bus over its 60 % budget "
                 f"(rcp-gateway bus-budget --xcp-odts 1 --rate-hz {rate_hz:g})")
    elif max_odt > allowed and 1 <= max_odt <= 252:
        warn(f"XCP: --xcp-max-odt {max_odt} allows a worst-case bus load of "
             f"{100 * xcp_bus_load(max_odt, rate_hz, motors=motors):.1f} % at {rate_hz:g} Hz, over the 60 % budget "
             f"({allowed} would keep it)")
    return XcpConfig(cmd_id=args.xcp_cmd_id, res_id=args.xcp_res_id, extended_id=args.xcp_extended_id,
                     idle_timeout_s=getattr(args, "xcp_idle_timeout", None), max_odt=max_odt)


def add_parsers(sub) -> None:
    """`rcp-gateway a2l`."""
    from rcp_gateway.algorithms.registry import ESC_ALGORITHMS
    a = sub.add_parser("a2l", help="write the A2L (ASAM MCD-2 MC) of the gateway's XCP memory for an algorithm")
    a.add_argument("--algorithm", choices=ESC_ALGORITHMS, default="yaw-rate")
    a.add_argument("-o", "--output", type=Path, help="A2L file to write (default: stdout)")
    a.add_argument("--rate-hz", type=float, default=200.0, help="gateway cycle rate: the DAQ event's period")
    a.add_argument("--vehicle-file", type=Path, help="vehicle TOML for the controller's calibration")
    add_xcp_id_args(a)
    a.set_defaults(func=cmd_a2l)


def cmd_a2l(args) -> int:
    from rcp_gateway.algorithms import make_controller
    from rcp_gateway.algorithms.vehicle import ControllerVehicleParams

    from rcp_gateway.xcp.a2l import generate_a2l
    from rcp_gateway.xcp.registry import Registry
    vehicle = ControllerVehicleParams.from_toml(args.vehicle_file) if args.vehicle_file else ControllerVehicleParams.from_toml()
    config = XcpConfig(cmd_id=args.xcp_cmd_id, res_id=args.xcp_res_id, extended_id=args.xcp_extended_id)
    registry = Registry(make_controller(args.algorithm, vehicle), vehicle=vehicle)
    text = generate_a2l(registry, config, rate_hz=args.rate_hz)
    if args.output is None:
        sys.stdout.write(text)
    else:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(text, encoding="latin-1")
        undeclared = registry.undeclared()
        print(f"wrote {args.output}: {len(registry.characteristics)} characteristics, "
              f"{len(registry.measurements)} measurements, XCP on CAN 0x{config.cmd_id:X}/0x{config.res_id:X}"
              + (f"; limits not declared (0.1..10x default): {', '.join(undeclared)}" if undeclared else ""))
    return 0


def budget_rows(odts_per_cycle: int, rate_hz: float, config: XcpConfig = XcpConfig()):
    """Bus-budget rows of an XCP session: DAQ frames of `odts_per_cycle` ODTs at every cycle,
    plus one command and one response per cycle (the most the slave answers while measuring
    is max_commands_per_cycle; a master waits for each response, one per cycle is its pace)."""
    from rcp_gateway.wire.budget import FrameLoad, worst_case_bits
    if not 0 <= odts_per_cycle <= config.max_odt:
        raise ValueError(f"--xcp-odts {odts_per_cycle} outside 0..{config.max_odt} (the slave's max_odt)")
    period = 1.0 / rate_hz
    rows = [FrameLoad("XCP_CMD (master)", config.cmd_id, 8, period, worst_case_bits(8)),
            FrameLoad("XCP_RES", config.res_id, 8, period, worst_case_bits(8))]
    if odts_per_cycle:
        rows.append(FrameLoad(f"XCP_DAQ ({odts_per_cycle} ODT/cycle)", config.res_id, 8, period / odts_per_cycle,
                              worst_case_bits(8)))
    return rows
