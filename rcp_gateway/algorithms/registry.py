"""The one registry of algorithms: name -> controller. The CLI, the runtime, compare, sweeps and
reports take their names from here.

Three kinds of name (docs/own-algorithm.md):
- a built-in: ALGORITHMS (`none`, `yaw-rate`, `lateral-force`, `combined`);
- an installed plugin: an entry point of the group ENTRY_POINT_GROUP (`rcp_gateway.algorithms`)
  in any distribution installed in this Python, `my-esc = "my_esc:OuterFrontEsc"`;
- `package.module:Class`: any importable class, without installing an entry point.
A plugin implements the EscController interface (interface.py), is built as `Class(vehicle,
**options)`, reports Algorithm.EXTERNAL in the status frame and is named by the name it was
selected with (the gateway's counters, compare's and simulate's results are keyed by it)."""
from __future__ import annotations

import functools
import importlib
import inspect
from importlib import metadata

from rcp_gateway.wire.codec import Algorithm

from .controllers import CombinedEsc, LateralForceEsc, NoEsc, YawRateEsc
from .interface import INPUT_FIELDS, EscController
from .vehicle import ControllerVehicleParams

ALGORITHMS = ("none", "yaw-rate", "lateral-force", "combined")   # the built-ins
ESC_ALGORITHMS = tuple(a for a in ALGORITHMS if a != "none")    # the built-ins that brake
ENTRY_POINT_GROUP = "rcp_gateway.algorithms"
_MEMBERS = ("name", "algorithm", "required_inputs", "optional_inputs", "step", "reset")


class AlgorithmError(ValueError):
    """An algorithm name that does not give a controller: one line, what to do."""


@functools.lru_cache(maxsize=1)
def installed_plugins() -> dict[str, metadata.EntryPoint]:
    """The entry points of ENTRY_POINT_GROUP in this Python (not loaded): name -> entry point.
    Read once per process (the scan of every installed distribution takes ~8 ms, and a
    GatewayConfig checks its names); installed_plugins.cache_clear() reads them again."""
    return {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}


def _origin(ep: metadata.EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    where = f" of {dist.metadata['Name']} {dist.version}" if dist is not None else ""
    return f"entry point '{ep.name} = {ep.value}'{where}"


def _clash(name: str, plugins: dict[str, metadata.EntryPoint]) -> AlgorithmError:
    return AlgorithmError(f"algorithm {name!r}: the {ENTRY_POINT_GROUP} {_origin(plugins[name])} takes "
                          f"the name of a built-in; rename the entry point in that package's pyproject.toml")


def algorithm_names() -> tuple[str, ...]:
    """Every name --algorithm accepts without a `module:Class`: the built-ins, then the
    installed plugins (a plugin that clashes with a built-in is not listed: it is an error)."""
    return ALGORITHMS + tuple(sorted(n for n in installed_plugins() if n not in ALGORITHMS))


def is_plugin(name: str) -> bool:
    return name not in ALGORITHMS


def describe_algorithms() -> str:
    """One paragraph for --help: the built-ins and the installed plugins with their origin."""
    plugins = installed_plugins()
    text = "built-in: " + ", ".join(ALGORITHMS)
    ok = sorted(n for n in plugins if n not in ALGORITHMS)
    text += "; installed plugins: " + (", ".join(f"{n} ({plugins[n].value})" for n in ok) if ok else "none")
    bad = sorted(n for n in plugins if n in ALGORITHMS)
    if bad:
        text += "; BROKEN (name of a built-in): " + ", ".join(_origin(plugins[n]) for n in bad)
    return text + "; or package.module:Class (docs/own-algorithm.md)"


def _unknown(name: str, plugins) -> AlgorithmError:
    ok = sorted(n for n in plugins if n not in ALGORITHMS)
    return AlgorithmError(f"unknown algorithm {name!r} (known: {', '.join(ALGORITHMS + tuple(ok))}; "
                          f"or package.module:Class for your own, see docs/own-algorithm.md)")


def _import_class(name: str, target: str):
    """`package.module:Class` -> the class; every failure one line."""
    module_name, _, attr = target.partition(":")
    if not module_name or not attr:
        raise AlgorithmError(f"algorithm {name!r}: expected package.module:Class")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name and (module_name == err.name or module_name.startswith(err.name + ".")):
            raise AlgorithmError(f"algorithm {name!r}: no module named {err.name!r} in this Python "
                                 f"(install its package here, or put its folder on PYTHONPATH)") from None
        raise AlgorithmError(f"algorithm {name!r}: importing {module_name} failed: {err}") from None
    except Exception as err:     # the plugin's own code failed while importing
        raise AlgorithmError(f"algorithm {name!r}: importing {module_name} failed: "
                             f"{type(err).__name__}: {err}") from None
    obj = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise AlgorithmError(f"algorithm {name!r}: module {module_name} has no class {attr!r}")
        obj = getattr(obj, part)
    return obj


def _check_class(name: str, target: str, cls) -> type:
    if not inspect.isclass(cls):
        raise AlgorithmError(f"algorithm {name!r}: {target} is a {type(cls).__name__}, not an EscController "
                             f"class (docs/own-algorithm.md)")
    missing = [m for m in ("step", "reset") if not callable(getattr(cls, m, None))]
    if missing:
        raise AlgorithmError(f"algorithm {name!r}: {target} is not an EscController: no method "
                             f"{', '.join(missing)} (rcp_gateway.algorithms.interface)")
    return cls


def plugin_class(name: str) -> type:
    """The class behind a plugin name (an entry point's or `package.module:Class`), checked
    to be a class with step() and reset(); AlgorithmError otherwise."""
    plugins = installed_plugins()
    if name in ALGORITHMS:
        if name in plugins:
            raise _clash(name, plugins)
        raise AlgorithmError(f"algorithm {name!r} is a built-in, not a plugin")
    if name in plugins:
        ep = plugins[name]
        target = ep.value
        if ":" not in target:
            raise AlgorithmError(f"algorithm {name!r}: the {_origin(ep)} names no class "
                                 f"(expected package.module:Class)")
    elif ":" in name:
        target = name
    else:
        raise _unknown(name, plugins)
    return _check_class(name, target, _import_class(name, target))


def check_algorithm(name: str) -> str:
    """name, if it gives a controller class (built-in, installed plugin, module:Class);
    AlgorithmError with one line otherwise. Cheap for a built-in."""
    if not isinstance(name, str) or not name:
        raise AlgorithmError(f"algorithm must be a name, got {name!r}")
    if name in ALGORITHMS:
        plugins = installed_plugins()
        if name in plugins:
            raise _clash(name, plugins)
        return name
    plugin_class(name)
    return name


def check_controller(name: str, ctrl) -> EscController:
    """A built plugin controller obeys the interface: every member, declared inputs that are
    EscInputs fields, Algorithm.EXTERNAL."""
    missing = [m for m in _MEMBERS if not hasattr(ctrl, m)]
    if missing:
        raise AlgorithmError(f"algorithm {name!r}: {type(ctrl).__name__} is not an EscController: "
                             f"missing {', '.join(missing)} (rcp_gateway.algorithms.interface)")
    for kind in ("required_inputs", "optional_inputs"):
        declared = getattr(ctrl, kind)
        if not isinstance(declared, (frozenset, set)) or not all(isinstance(f, str) for f in declared):
            raise AlgorithmError(f"algorithm {name!r}: {kind} must be a frozenset of EscInputs field names, "
                                 f"got {declared!r}")
        unknown = sorted(set(declared) - set(INPUT_FIELDS))
        if unknown:
            raise AlgorithmError(f"algorithm {name!r}: {kind} names {', '.join(unknown)}, not EscInputs "
                                 f"fields (known: {', '.join(INPUT_FIELDS)})")
    if ctrl.algorithm != Algorithm.EXTERNAL:
        raise AlgorithmError(f"algorithm {name!r}: a plugin reports algorithm = Algorithm.EXTERNAL in the "
                             f"status frame, not {ctrl.algorithm!r} (that value belongs to a built-in)")
    return ctrl


def make_controller(name: str, vehicle: ControllerVehicleParams | None = None,
                    **options) -> EscController:
    """Build a controller by name. options: gain fields of the controller's gains dataclass
    (e.g. kp=...), allocation="qp"|"rule", or allocation_config=AllocationConfig(...); a
    plugin gets them as keyword arguments, Class(vehicle, **options)."""
    if name == "none":
        if options:
            raise TypeError(f"controller 'none' takes no options, got {sorted(options)}")
        return NoEsc()
    if vehicle is None:
        vehicle = ControllerVehicleParams.from_toml()
    if name == "yaw-rate":
        return YawRateEsc(vehicle, **options)
    if name == "lateral-force":
        return LateralForceEsc(vehicle, **options)
    if name == "combined":
        return CombinedEsc(vehicle, **options)
    cls = plugin_class(name)
    try:
        ctrl = cls(vehicle, **options)
    except Exception as err:
        raise AlgorithmError(f"algorithm {name!r}: {cls.__module__}.{cls.__qualname__}(vehicle"
                             f"{', **options' if options else ''}) failed: {type(err).__name__}: {err}") from None
    check_controller(name, ctrl)
    try:
        ctrl.name = name           # results and counters are keyed by the name it was selected with
    except AttributeError:
        raise AlgorithmError(f"algorithm {name!r}: {type(ctrl).__name__}.name must be a plain attribute "
                             f"(the registry sets it to the name the algorithm was selected with)") from None
    return ctrl
