#!/usr/bin/env python3
"""THE test command: `python tests/run_all.py [options] [extra pytest args]`.

1. Host stage: `python -m pytest` on everything but the vcan suite (`-m "not vcan"`).
2. vcan stage: `python -m pytest tests/vcan -m vcan`, which needs a kernel SocketCAN vcan0:
   - natively, if vcan0 exists (or can be created: tried when root);
   - else inside a virtme-ng guest (vng + /boot/vmlinuz-*, TCG: no KVM), which sees this
     machine's files read-only and writes its results to a temporary --rwdir.
   Without vcan0 and without vng/kernel the stage is skipped with a notice (exit 0),
   unless CI=true or --require-vcan: then a vcan suite that did not run is a failure.

Extra arguments (e.g. `-k codec`, `-x`) go to pytest in both stages.
Exit status: non-zero if the host suite failed, the vcan suite failed, or the vcan suite
did not run (0 tests or all skipped) while required.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VCAN_DIR = "tests/vcan"
CHANNEL = "vcan0"
NO_TESTS = 5   # pytest's exit code for "no tests collected"
GET_THE_GUEST = ("to run it here: `apt-get install qemu-system-x86 linux-image-amd64 can-utils "
                 "busybox-static` and `pip install virtme-ng` (into this venv), or create vcan0 "
                 "(`sudo modprobe vcan; sudo ip link add dev vcan0 type vcan; sudo ip link set up vcan0`)")


def log(msg: str = ""):
    print(f"[run_all] {msg}" if msg else "", flush=True)


# -- environment --------------------------------------------------------------------------
def installed_non_editable() -> bool:
    """Is rcp-gateway installed (not editable) for this interpreter?"""
    try:
        import importlib.metadata as md
        dist = md.distribution("rcp-gateway")
    except Exception:
        return False
    direct = dist.read_text("direct_url.json")
    return not (direct and json.loads(direct).get("dir_info", {}).get("editable"))


def pytest_env() -> dict[str, str]:
    env = dict(os.environ)
    # `python -m pytest` puts the cwd (the checkout) first on sys.path, so the checkout would
    # shadow an installed package. Where the package is installed (CI: `pip install .`),
    # PYTHONSAFEPATH=1 (Python >= 3.11) drops that entry: tests exercise the installed
    # package and its package data. Not set otherwise, so a plain checkout still works.
    if installed_non_editable() and sys.version_info >= (3, 11):
        env["PYTHONSAFEPATH"] = "1"
    env.setdefault("PYTHONDONTWRITEBYTECODE", "1")
    return env


def vcan_reason(channel: str = CHANNEL) -> str | None:
    """None if `channel` is a usable SocketCAN interface here, else why not."""
    if not hasattr(socket, "AF_CAN"):
        return "Python has no AF_CAN"
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as err:
        return f"kernel has no SocketCAN ({err.strerror})"
    try:
        s.bind((channel,))
    except OSError as err:
        return f"no interface {channel} ({err.strerror})"
    finally:
        s.close()
    return None


def try_create_vcan(channel: str = CHANNEL) -> None:
    """As root, try to create vcan0; failures are harmless (e.g. a kernel without CAN)."""
    if os.geteuid() != 0:
        return
    for cmd in (["modprobe", "vcan"], ["ip", "link", "add", "dev", channel, "type", "vcan"],
                ["ip", "link", "set", "up", channel]):
        try:
            subprocess.run(cmd, capture_output=True, timeout=20)
        except (OSError, subprocess.TimeoutExpired):
            return


def find_vng() -> str | None:
    found = shutil.which("vng")
    if found:
        return found
    beside = Path(sys.executable).parent / "vng"   # the venv of this interpreter
    return str(beside) if beside.exists() else None


def _version_key(path: Path):
    return [int(p) if p.isdigit() else p for p in re.split(r"[.\-+~]", path.name[len("vmlinuz-"):])]


def find_kernel() -> Path | None:
    kernels = sorted(Path("/boot").glob("vmlinuz-*"), key=_version_key)
    readable = [k for k in kernels if os.access(k, os.R_OK)]
    return readable[-1] if readable else None


# -- running pytest -----------------------------------------------------------------------
def run_pytest(args: list[str], env: dict[str, str], log_path: Path | None = None) -> int:
    cmd = [sys.executable, "-m", "pytest", *args]
    log("$ " + shlex.join(cmd) + (" (PYTHONSAFEPATH=1)" if env.get("PYTHONSAFEPATH") else ""))
    if log_path is None:
        return subprocess.call(cmd, cwd=ROOT, env=env)
    with open(log_path, "w") as out:   # tee: the log is printed and kept
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        for line in proc.stdout:
            sys.stdout.write(line)
            out.write(line)
        return proc.wait()


def junit_counts(path: Path) -> dict[str, int] | None:
    """tests/failures/errors/skipped/passed from a junit xml, None if absent or unreadable."""
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError):
        return None
    suites = [root] if root.tag == "testsuite" else root.findall("testsuite")
    c = {k: sum(int(s.get(k, 0)) for s in suites) for k in ("tests", "failures", "errors", "skipped")}
    c["passed"] = c["tests"] - c["failures"] - c["errors"] - c["skipped"]
    return c


def junit_properties(path: Path) -> list[str]:
    """'test: name=value' for every record_property of the vcan tests (their measured figures)."""
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError):
        return []
    return [f"{case.get('name')}: {prop.get('name')} = {prop.get('value')}"
            for case in root.iter("testcase") for prop in case.iter("property")]


GUEST_SCRIPT = """\
#!/bin/sh
# Runs as root inside the virtme-ng guest; everything it reports goes to $R (the rwdir).
R={results}
export PATH={path}
export HOME=$R PYTHONDONTWRITEBYTECODE=1 RCP_VCAN_CHANNEL={channel} {extra_env}
# One numba cache for every process of the suite. The checkout and site-packages are read-only
# here, so each plant process would otherwise compile the step kernel itself: seconds on the host,
# minutes on the emulated CPU, inside the tests' start-up budget.
export NUMBA_CACHE_DIR=$R/numba
cd {root} || {{ echo 96 > $R/rc; exit 0; }}
{{ modprobe vcan && ip link add dev {channel} type vcan && ip link set up {channel} && ip -details link show {channel}; }} > $R/setup.log 2>&1
if [ $? -ne 0 ]; then echo 97 > $R/rc; exit 0; fi
# Compile once, before any test's clock runs (the same warm-up as `sim-plant run`'s).
{{ t0=$(date +%s); {python} -c {warmup}; echo "numba warm-up rc=$? in $(( $(date +%s) - t0 )) s"; }} > $R/warmup.log 2>&1
{pytest} > $R/vcan.log 2>&1
echo $? > $R/rc
"""


# numba's compiled code, compiled (or loaded) once for every process of the guest: the plant's
# kernel and the brakes-only allocation's kernel (rcp_gateway.algorithms._allocation_kernel)
WARMUP = ("from sim_plant.cli import warm_up_plant; warm_up_plant(); "
          "from rcp_gateway.algorithms._allocation_kernel import compiled; compiled()")


def run_in_guest(vng: str, kernel: Path, pytest_args: list[str], env: dict[str, str],
                 results: Path, opts) -> int | None:
    """Boot the guest, run the vcan suite there. Returns pytest's exit code, None if the
    guest did not get that far (the reason is printed)."""
    extra_env = " ".join(f"{k}={shlex.quote(env[k])}" for k in ("CI", "PYTHONSAFEPATH",
                                                                  "RCP_GATEWAY_EXPECT_INSTALLED")
                         if k in env)
    guest_path = ":".join([str(Path(sys.executable).parent), str(Path(vng).parent),
                           env.get("PATH", ""), "/usr/sbin:/sbin:/usr/bin:/bin"])
    pytest_cmd = shlex.join([sys.executable, "-m", "pytest", *pytest_args])
    script = results / "guest.sh"
    script.write_text(GUEST_SCRIPT.format(results=shlex.quote(str(results)),
                                          path=shlex.quote(guest_path), channel=CHANNEL,
                                          extra_env=extra_env, root=shlex.quote(str(ROOT)),
                                          pytest=pytest_cmd, python=shlex.quote(sys.executable),
                                          warmup=shlex.quote(WARMUP)))
    cmd = [vng, "--run", str(kernel), "--user", "root", "-m", opts.memory,
           "--cpus", str(opts.cpus), "--rwdir", str(results)]
    if not opts.kvm:
        cmd.insert(1, "--disable-kvm")   # KVM hangs at early boot on nested-virt CI machines
    cmd += ["--", f"sh {shlex.quote(str(script))}"]
    vng_env = dict(env, PATH=f"{Path(vng).parent}:{env.get('PATH', '')}")  # vng calls virtme-run
    log("$ " + shlex.join(cmd))
    log(f"guest: {pytest_cmd}")
    vng_log = results / "vng.log"
    with open(vng_log, "w") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=vng_env, start_new_session=True)
        try:
            proc.wait(timeout=opts.guest_timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)   # the session of vng and its qemu only
            proc.wait()
            log(f"ERROR: the guest did not finish within {opts.guest_timeout} s (--guest-timeout)")
    rc_file = results / "rc"
    if not rc_file.exists():
        log(f"ERROR: the guest wrote no result (vng exit {proc.returncode}). Tail of {vng_log}:")
        print("\n".join(vng_log.read_text(errors="replace").splitlines()[-40:]))
        return None
    rc = int(rc_file.read_text().strip() or 99)
    if rc in (96, 97):
        log(f"ERROR: guest setup failed ({'cd ' + str(ROOT) if rc == 96 else 'vcan0 creation'}):")
        print((results / "setup.log").read_text(errors="replace") if (results / "setup.log").exists() else "")
        return None
    return rc


# -- main -----------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 epilog="Unknown arguments are passed to pytest in both stages.")
    stage = ap.add_mutually_exclusive_group()
    stage.add_argument("--host-only", action="store_true", help="skip the vcan stage")
    stage.add_argument("--vcan-only", action="store_true", help="skip the host stage")
    ap.add_argument("--require-vcan", action="store_true",
                    help="fail if the vcan suite does not run (implied by CI=true)")
    ap.add_argument("--no-guest", action="store_true", help="never boot a guest (native vcan0 only)")
    ap.add_argument("--memory", default="2G", help="guest memory (default 2G)")
    ap.add_argument("--cpus", type=int, default=2, help="guest CPUs (default 2)")
    ap.add_argument("--guest-timeout", type=float, default=3600.0,
                    help="seconds before the guest is killed (default 3600)")
    ap.add_argument("--kernel", type=Path, help="guest kernel (default: newest /boot/vmlinuz-*)")
    ap.add_argument("--kvm", action="store_true", help="let vng use KVM (default: TCG, --disable-kvm)")
    ap.add_argument("--keep-results", action="store_true", help="keep the vcan results directory")
    opts, extra = ap.parse_known_args(argv)
    ci = os.environ.get("CI", "").lower() == "true"
    require_vcan = opts.require_vcan or ci
    env = pytest_env()
    failed: list[str] = []
    summary: list[str] = []

    if not opts.vcan_only:
        log("== host stage: everything but the vcan suite ==")
        t0 = time.monotonic()
        # one broken module must not hide the results of all the others (exit stays non-zero)
        rc = run_pytest(["-m", "not vcan", "--continue-on-collection-errors", *extra], env)
        dt = time.monotonic() - t0
        if rc == NO_TESTS and extra:
            summary.append(f"host suite: no tests selected by {shlex.join(extra)} ({dt:.1f} s)")
        elif rc != 0:
            failed.append("host suite" + (" collected no tests" if rc == NO_TESTS else f" (pytest exit {rc})"))
            summary.append(f"host suite: FAILED, pytest exit {rc} ({dt:.1f} s)")
        else:
            summary.append(f"host suite: passed ({dt:.1f} s)")

    if not opts.host_only:
        log("== vcan stage ==")
        t0 = time.monotonic()
        results = Path(tempfile.mkdtemp(prefix="rcp-vcan-"))
        os.chmod(results, 0o777)                    # the guest may write as another uid
        pytest_args = [VCAN_DIR, "-m", "vcan", "-v", "-rs", "-p", "no:cacheprovider", "-o", "junit_family=xunit1",
                       f"--junitxml={results / 'vcan.xml'}", *extra]
        where, rc = None, None
        reason = vcan_reason()
        if reason:
            try_create_vcan()
            reason = vcan_reason()
        if reason is None:
            where = "native"
            log(f"{CHANNEL} is usable here: running the vcan suite natively")
            rc = run_pytest(pytest_args, env, results / "vcan.log")
        elif opts.no_guest:
            log(f"vcan stage SKIPPED: {reason}; --no-guest given")
        else:
            vng, kernel = find_vng(), opts.kernel or find_kernel()
            kernel = kernel if kernel and kernel.is_file() and os.access(kernel, os.R_OK) else None
            if vng and kernel:
                where = f"guest ({kernel.name}, TCG)" if not opts.kvm else f"guest ({kernel.name}, KVM)"
                log(f"no usable {CHANNEL} here ({reason}): booting a virtme-ng guest")
                rc = run_in_guest(vng, kernel, pytest_args, env, results, opts)
                if (results / "vcan.log").exists():
                    log("---- guest pytest log ----")
                    print((results / "vcan.log").read_text(errors="replace"), end="")
                    log("---- end of guest pytest log ----")
            else:
                missing = [n for n, ok in (("vng (virtme-ng)", vng),
                                           (f"readable kernel {opts.kernel or '/boot/vmlinuz-*'}", kernel))
                           if not ok]
                log(f"vcan stage SKIPPED: no usable {CHANNEL} ({reason}) and no {' nor '.join(missing)}; "
                    + GET_THE_GUEST)
        dt = time.monotonic() - t0
        counts = junit_counts(results / "vcan.xml") if where else None
        if counts:
            ran = counts["tests"] - counts["skipped"]
            line = (f"vcan suite ({where}): {counts['tests']} tests, {ran} run, {counts['passed']} passed, "
                    f"{counts['failures'] + counts['errors']} failed, {counts['skipped']} skipped; "
                    f"pytest exit {rc}; wall time {dt:.1f} s")
        else:
            ran = 0
            line = (f"vcan suite: did not run ({where or 'skipped'}"
                    + (f", pytest exit {rc}" if rc is not None else "") + f"); wall time {dt:.1f} s")
        summary.append(line)
        summary.extend("  " + p for p in (junit_properties(results / "vcan.xml") if where else []))
        if rc not in (None, 0, NO_TESTS) or (counts and counts["failures"] + counts["errors"]):
            failed.append("vcan suite")
        elif where and rc is None:
            failed.append("vcan suite (the guest did not run it)")
        elif ran == 0:
            if require_vcan:
                failed.append("vcan suite did not run (required: " + ("CI=true" if ci else "--require-vcan") + ")")
            else:
                summary.append("NOTE: the vcan suite did not run; " + GET_THE_GUEST)
        if (opts.keep_results or failed) and any(results.iterdir()):
            summary.append(f"vcan results kept in {results}")
        else:
            shutil.rmtree(results, ignore_errors=True)

    log("== summary ==")
    for line in summary:
        log(line)
    if failed:
        log("FAILED: " + "; ".join(failed))
        return 1
    log("OK")
    return 0


if __name__ == "__main__":
    sys.exit(main())
