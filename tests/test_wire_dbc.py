"""The DBC itself: loads strictly, is complete, marks what the project invented, fits the
bus budget, and ships inside the package (an installed gateway must find it)."""
from __future__ import annotations

import importlib.metadata
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import cantools
import pytest

from rcp_gateway.wire import budget
from rcp_gateway.wire.codec import Codec, default_dbc_path

ROOT = Path(__file__).resolve().parents[1]
DBC = ROOT / "dbc" / "rcp_gateway.dbc"
DOCUMENTED_IDS = {0x2A1, 0x3A0}   # thesis Tables 4.1/4.2; every other frame is ours


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(DBC), strict=True)


def test_dbc_loads_in_strict_mode(db):
    # strict=True: overlapping signals or signals outside the frame raise on load.
    assert len(db.messages) == 13    # 10 + the motor frames 0x120, 0x3A1 (issue 16) + GW_Reference 0x3B1 (monitor)
    assert {m.frame_id for m in db.messages} >= DOCUMENTED_IDS


def test_checkout_dbc_is_the_one_the_codec_uses():
    assert Path(default_dbc_path()).read_bytes() == DBC.read_bytes()


def test_every_frame_is_classic_can_with_standard_id(db):
    for m in db.messages:
        assert not m.is_extended_frame and not m.is_fd, m.name
        assert m.frame_id <= 0x7FF and 0 <= m.length <= 8, m.name


def test_every_frame_has_sender_receivers_and_cycle_time(db):
    nodes = {n.name for n in db.nodes}
    for m in db.messages:
        assert m.senders and set(m.senders) <= nodes, m.name
        for sig in m.signals:
            assert sig.receivers and set(sig.receivers) <= nodes, (m.name, sig.name)
        assert m.cycle_time and m.cycle_time > 0, f"{m.name}: no GenMsgCycleTime"


def test_every_signal_has_a_range_and_a_unit_known_to_the_codec(db):
    codec = Codec(DBC)
    for m in db.messages:
        for sig in m.signals:
            assert sig.minimum is not None and sig.maximum is not None, sig.name
            assert sig.minimum < sig.maximum, sig.name
        # every signal has a name in the code, but the E2E CRC, which the codec checks, not decodes
        assert len(codec.signal_names(m.name)) + codec.is_protected(m.name) == len(m.signals)


def test_project_defined_frames_say_so(db):
    for m in db.messages:
        comment = m.comment or ""
        if m.frame_id in DOCUMENTED_IDS:
            assert "PROJECT-DEFINED" not in comment and "Documented" in comment, m.name
        else:
            assert "PROJECT-DEFINED" in comment, f"{m.name} (0x{m.frame_id:X}) not marked"


def test_documented_frames_have_the_documented_names_and_directions(db):
    cmd = db.get_message_by_frame_id(0x3A0)
    assert cmd.senders == ["GW"] and cmd.length == 8
    assert {s.receivers[0] for s in cmd.signals} == {"HCU"}
    whl = db.get_message_by_frame_id(0x2A1)
    assert whl.senders == ["HCU"] and whl.length == 8
    assert [s.name for s in whl.signals] == ["WHEEL_FL_SPD", "WHEEL_FR_SPD", "WHEEL_RL_SPD",
                                             "WHEEL_RR_SPD"]


def test_control_mode_value_table(db):
    sig = db.get_message_by_frame_id(0x3A0).get_signal_by_name("Control_Mode")
    assert {int(k): str(v) for k, v in sig.choices.items()} == {0: "Passive", 1: "PressureControl"}
    assert (sig.start, sig.length, sig.minimum, sig.maximum) == (60, 4, 0, 1)


# -- bus budget -------------------------------------------------------------------------
def test_worst_case_bits_by_hand():
    # 8n + 47 + floor((34 + 8n - 1) / 4): n=8 -> 64 + 47 + floor(97/4)=24 -> 135;
    # n=0 -> 0 + 47 + floor(33/4)=8 -> 55.
    assert budget.worst_case_bits(8) == 64 + 47 + 24 == 135
    assert budget.worst_case_bits(0) == 47 + 8
    assert budget.worst_case_bits(1) == 8 + 47 + 10
    for bad in (-1, 9, 64):
        with pytest.raises(ValueError):
            budget.worst_case_bits(bad)


def test_bus_load_under_60_percent(db):
    rows = budget.bus_budget(Codec(DBC))
    assert [r.frame_id for r in rows] == sorted(m.frame_id for m in db.messages)
    # By hand from the DBC: every frame is 8 bytes -> 135 bits, at 1000/cycle_ms per second.
    by_hand = sum(135 * 1000.0 / m.cycle_time for m in db.messages if m.length == 8)
    assert all(m.length == 8 for m in db.messages)
    total = sum(r.bits_per_s for r in rows)
    assert total == pytest.approx(by_hand)
    load = total / budget.BITRATE_DEFAULT
    assert load < budget.LOAD_LIMIT == 0.60
    text = budget.format_budget(rows)
    assert text.rstrip().endswith("OK") and f"{100 * load:.1f} %" in text


def test_budget_reports_over_budget_at_a_low_bitrate():
    rows = budget.bus_budget(Codec(DBC))
    assert budget.format_budget(rows, bitrate=125_000).rstrip().endswith("OVER BUDGET")


def test_budget_refuses_a_frame_without_cycle_time(tmp_path):
    text = DBC.read_text().replace('BA_ "GenMsgCycleTime" BO_ 944 5;\n', "")
    path = tmp_path / "no_cycle.dbc"
    path.write_text(text)
    with pytest.raises(ValueError, match="GW_Status has no GenMsgCycleTime"):
        budget.bus_budget(Codec(path))


# -- packaging: the installed package finds its DBC ---------------------------------------
PACKAGE_DATA = ("rcp_gateway/_dbc/rcp_gateway.dbc", "sim_plant/vehicles/suv_thesis.toml")


def _installed_distribution():
    """The installed, non-editable rcp-gateway distribution, or None."""
    try:
        dist = importlib.metadata.distribution("rcp-gateway")
    except importlib.metadata.PackageNotFoundError:
        return None
    direct = dist.read_text("direct_url.json")
    if direct and json.loads(direct).get("dir_info", {}).get("editable"):
        return None
    return dist


@pytest.mark.slow
def test_wheel_contains_the_dbc_and_vehicle_data(tmp_path):
    """Build a wheel from a copy of the sources (so no build/ or egg-info lands in the
    checkout) and look inside. ~5 s with pip's build isolation (needs the registry)."""
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE", "setup.py", "setup.cfg", "MANIFEST.in"):
        if (ROOT / name).exists():
            shutil.copy2(ROOT / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in ("rcp_gateway", "sim_plant", "dbc"):
        shutil.copytree(ROOT / name, src / name, ignore=ignore)
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path / "wh"), str(src)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, f"{' '.join(cmd)} failed:\n{proc.stdout}\n{proc.stderr}"
    (wheel,) = (tmp_path / "wh").glob("rcp_gateway-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    missing = [p for p in PACKAGE_DATA if p not in names]
    assert not missing, f"{wheel.name} lacks {missing}; it has:\n" + "\n".join(sorted(names))


def test_installed_package_finds_its_dbc():
    """Where the package is installed (CI: `pip install .`, not editable), the code that
    runs must be the installed one and it must find the packaged DBC, not the checkout's."""
    dist = _installed_distribution()
    if dist is None:
        if os.environ.get("RCP_GATEWAY_EXPECT_INSTALLED") == "1":
            pytest.fail("RCP_GATEWAY_EXPECT_INSTALLED=1 but rcp-gateway is not installed "
                        "(non-editable) in " + sys.prefix)
        pytest.skip("rcp-gateway is not installed (non-editable) here; CI installs it")
    files = {str(f) for f in dist.files or ()}
    missing = [p for p in PACKAGE_DATA if p not in files]
    assert not missing, f"installed rcp-gateway lacks {missing}"
    import rcp_gateway
    pkg_dir = Path(rcp_gateway.__file__).resolve().parent
    # (compare with the checkout's own dirs: CI's .venv lives inside the checkout)
    if pkg_dir == ROOT / "rcp_gateway":
        pytest.fail(f"tests import the checkout ({pkg_dir}), not the installed package: "
                    "run them through tests/run_all.py, which sets PYTHONSAFEPATH")
    assert Path(dist.locate_file("rcp_gateway")).resolve() == pkg_dir
    path = Path(default_dbc_path()).resolve()
    assert path != DBC.resolve() and pkg_dir in path.parents, path
    assert path.read_bytes() == DBC.read_bytes()
    assert Codec().dbc_path.resolve() == path


def test_pyproject_lists_every_package():
    """pyproject.toml names its packages explicitly (the DBC folder is mapped); none may be forgotten."""
    import tomllib
    from setuptools import find_packages
    root = Path(__file__).resolve().parents[1]
    listed = set(tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {p for p in find_packages(str(root), include=["rcp_gateway*", "sim_plant*"])}
    assert found | {"rcp_gateway._dbc"} == listed
