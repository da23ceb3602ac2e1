"""python-can is imported without asammdf (rcp_gateway/__init__.py) and MF4 still works:
our recorder and reader, and python-can's own Logger/LogReader in the same process."""
import subprocess
import sys

import pytest

pytest.importorskip("asammdf")

SCRIPT = r'''
import sys
import rcp_gateway.cli.main, sim_plant.cli            # what every command imports
assert "can" in sys.modules
assert "asammdf" not in sys.modules and "pandas" not in sys.modules, "asammdf imported at start-up"
import can
from rcp_gateway.logs.reader import read_log
from rcp_gateway.logs.recorder import write_mf4
src, ours, theirs = sys.argv[1:4]
with open(src, "w") as f:
    for i in range(20):
        f.write(f"({i * 0.005:.6f}) vcan0 2A1#{i:02X}00000000000000\n")
assert write_mf4(src, ours) == 20
assert "asammdf" in sys.modules
back = list(read_log(ours))
assert [m.data[0] for m in back] == list(range(20)), back
with can.Logger(theirs) as log:                     # python-can's own suffix table
    for m in back:
        log.on_message_received(m)
assert [m.data[0] for m in can.LogReader(theirs)] == list(range(20))
print("ok")
'''


def test_commands_start_without_asammdf_and_mf4_still_reads_and_writes(tmp_path):
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path / "a.log"), str(tmp_path / "ours.mf4"),
                          str(tmp_path / "theirs.mf4")], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_asammdf_already_imported_is_left_alone():
    code = ("import asammdf, sys; import rcp_gateway; import can.io.mf4 as m; "
            "assert m.asammdf is not None; assert sys.modules['asammdf'] is asammdf; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
