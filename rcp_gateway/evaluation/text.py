"""Numbers and counts as the commands print them (a leaf: no imports)."""
from __future__ import annotations


def number(value: float, spec: str = ".2f") -> str:
    """format(value, spec), but a value that rounds to zero is `0.00`, never `-0.00` (a yaw-rate
    ratio of -0.001 % is no rebound, and a float -0.0 is no sign)."""
    text = format(value, spec)
    if text.startswith("-") and float(text) == 0.0:
        return text[1:]
    return text


def plural(count, word: str, words: str | None = None) -> str:
    """`1 intervention`, `3 interventions`, `0 logs` (words: an irregular plural)."""
    return f"{count} {word if count == 1 else (words or word + 's')}"


# a key's unit from its name's ending (the project's spelling: SI inside, units in names)
UNIT_SUFFIXES = (("_deg_s", "deg/s"), ("_dps", "deg/s"), ("_rad_s", "rad/s"), ("_bar_s", "bar s"), ("_kph", "km/h"),
                 ("_kmh", "km/h"), ("_mps", "m/s"), ("_deg", "deg"), ("_rad", "rad"), ("_ms", "ms"), ("_hz", "Hz"),
                 ("_bar", "bar"), ("_kj", "kJ"), ("_kn", "kN"), ("_pct", "%"), ("_m", "m"), ("_s", "s"), ("_g", "g"),
                 ("_n", "N"))


def split_unit(key: str) -> tuple[str, str]:
    """`amplitude_deg` -> ("amplitude", "deg"); `mu` -> ("mu", "")."""
    for suffix, unit in UNIT_SUFFIXES:
        if key.endswith(suffix) and len(key) > len(suffix):
            return key[: -len(suffix)].replace("_", " "), unit
    return key.replace("_", " "), ""


def readable(value, spec: str = "") -> str:
    """A value as a person reads it: floats rounded to 3 significant digits (or `spec`),
    never `-0.00`; bools yes/no; lists joined; dicts as `name value unit, ...`."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if value != value or value in (float("inf"), float("-inf")):
            return str(value)
        if spec:
            return number(value, spec)
        if value == int(value) and abs(value) < 1e6:
            return str(int(value))
        a = abs(value)
        return number(value, ".3g" if a < 1 else ".2f" if a < 100 else ".1f" if a < 1e4 else ".0f")
    if isinstance(value, dict):
        return describe_params(value)
    if isinstance(value, (list, tuple)):
        return ", ".join(readable(v) for v in value)
    return str(value)


def describe_params(params: dict | None) -> str:
    """{"amplitude_deg": 270.0, "mu": 0.3} -> `amplitude 270 deg, mu 0.3` (never a raw dict)."""
    parts = []
    for k, v in (params or {}).items():
        name, unit = split_unit(str(k))
        parts.append(f"{name} {readable(v)}" + (f" {unit}" if unit and not isinstance(v, (dict, list, str, bool))
                                                   else ""))
    return ", ".join(parts)
