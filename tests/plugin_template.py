"""The own-algorithm template, taken from docs/own-algorithm.md itself (its ```LANG file=NAME
blocks), so the page cannot drift from what the tests build and run."""
from __future__ import annotations

import re
import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:
    import tomli as tomllib

DOC = Path(__file__).resolve().parents[1] / "docs" / "own-algorithm.md"
_BLOCK = re.compile(r"^```\w+ file=(\S+)\n(.*?)^```", re.S | re.M)


def template_files() -> dict[str, str]:
    """File name -> text of every template file in the doc."""
    files = dict(_BLOCK.findall(DOC.read_text(encoding="utf-8")))
    assert {"pyproject.toml", "my_esc.py"} <= set(files), f"{DOC}: template blocks missing: {sorted(files)}"
    return files


def write_template(dest: Path) -> Path:
    dest.mkdir(parents=True, exist_ok=True)
    for name, text in template_files().items():
        (dest / name).write_text(text, encoding="utf-8")
    return dest


def entry_points() -> dict[str, str]:
    """The template's rcp_gateway.algorithms entry points: name -> module:Class."""
    meta = tomllib.loads(template_files()["pyproject.toml"])
    return dict(meta["project"]["entry-points"]["rcp_gateway.algorithms"])
