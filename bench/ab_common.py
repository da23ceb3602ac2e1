"""What every bench/ab_*.py A/B tool shares: the two trees on the command line, a worker run in a
subprocess on one tree (its last stdout line is its JSON), old and new alternating in pairs (old,
new, then new, old, ...: both see the same minutes of a shared machine, and a drift of the load
is not always charged to the same tree), a long-lived worker fed line by line, one tree's module
loaded beside the other's, and the load average printed with the figures.

    from ab_common import add_tree_args, trees_of, run_pairs, load_average
    ap = argparse.ArgumentParser(); add_tree_args(ap); args = ap.parse_args()
    runs = run_pairs(WORKER_CODE, trees_of(args), pairs=3, argv=lambda tag: [str(n)],
                     report=lambda k, tag, result, load: print(k, tag, result, load))

A worker's code gets its tree as sys.argv[1] (then the tool's own arguments), puts the tree
first on sys.path and checks that it imported that tree's rcp_gateway (worker_prelude()).
The tools import this module from their own folder: `python bench/ab_X.py` puts bench/ first
on sys.path.
"""
from __future__ import annotations

import importlib
import importlib.util
import json
import os
import subprocess
import sys
from typing import Callable, Iterable

CHECKOUT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))   # the checkout of these tools
TAGS = ("old", "new")


def add_tree_args(ap, new_default: str | None = None) -> None:
    """OLD (a tree, e.g. `git archive REV | tar -x -C /tmp/old`) and [NEW] (default: new_default,
    else the current directory)."""
    ap.add_argument("old", help="the old source tree")
    ap.add_argument("new", nargs="?", default=new_default if new_default is not None else os.getcwd(),
                    help="the new source tree (default: %(default)s)")


def trees_of(args) -> dict[str, str]:
    """{"old": abspath, "new": abspath} of the parsed tree arguments."""
    return {"old": os.path.abspath(args.old), "new": os.path.abspath(args.new)}


def load_average(sep: str = " ", spec: str = ".2f") -> str:
    """The 1, 5 and 15 min load averages, e.g. '0.61 0.72 0.80'."""
    return sep.join(format(x, spec) for x in os.getloadavg())


def load1() -> float:
    """The 1 min load average."""
    return os.getloadavg()[0]


def pair_order(k: int) -> tuple[str, str]:
    """The order of pair k (0-based): old, new for even k, new, old for odd."""
    return TAGS if k % 2 == 0 else TAGS[::-1]


def worker_prelude() -> str:
    """The lines a worker's code starts with: its tree (sys.argv[1]) first on sys.path, and
    that tree's rcp_gateway imported (assert)."""
    return ("import sys\nsys.path.insert(0, sys.argv[1])\nimport rcp_gateway\n"
            "assert rcp_gateway.__file__.startswith(sys.argv[1]), rcp_gateway.__file__\n")


def run_worker(code: str, tree: str, argv: Iterable = (), tag: str | None = None) -> dict:
    """Run `code` in a fresh interpreter on `tree` (sys.argv = ['-c', tree, *argv]) and return the
    JSON of its last stdout line; a failing worker ends the tool with its stderr."""
    p = subprocess.run([sys.executable, "-c", code, tree, *map(str, argv)], capture_output=True, text=True)
    if p.returncode:
        sys.exit(f"{tag or tree} failed:\n{p.stderr[-3000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def run_pairs(code: str, trees: dict[str, str], pairs: int, argv: Callable[[str], Iterable] | Iterable = (),
              report: Callable[[int, str, dict, float], None] | None = None,
              pair_done: Callable[[int, dict[str, dict]], None] | None = None) -> dict[str, list[dict]]:
    """`pairs` pairs of worker runs, one per tree each, in pair_order (old, new; new, old; ...).
    argv: the worker's arguments after its tree (or a function of the tag giving them).
    report(k, tag, result, load) after each run (k 0-based; load: the 1 min load average
    before that run); pair_done(k, {"old": result, "new": result}) after each pair.
    Returns {"old": [results in pair order], "new": [...]}."""
    runs: dict[str, list[dict]] = {t: [] for t in TAGS}
    for k in range(pairs):
        got = {}
        for tag in pair_order(k):
            load = load1()
            got[tag] = run_worker(code, trees[tag], argv(tag) if callable(argv) else argv, tag)
            runs[tag].append(got[tag])
            if report is not None:
                report(k, tag, got[tag], load)
        if pair_done is not None:
            pair_done(k, got)
    return runs


def median(xs):
    """The upper median (the middle element of the sorted values; of an even count the upper one)."""
    xs = sorted(xs)
    return xs[len(xs) // 2]


class Worker:
    """A long-lived worker process on one tree, asked line by line: it prints JSON lines while it
    gets ready (kept in `preamble`), then 'ready'; every line sent gets one JSON line back."""

    def __init__(self, code: str, tree: str, argv: Iterable = ()):
        self.proc = subprocess.Popen([sys.executable, "-c", code, tree, *map(str, argv)], text=True,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self.preamble: list[dict] = []
        for line in self.proc.stdout:
            if line.strip() == "ready":
                break
            self.preamble.append(json.loads(line))
        else:
            sys.exit(f"worker on {tree} ended before it was ready (status {self.proc.wait()})")

    def ask(self, line: str) -> dict:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        answer = self.proc.stdout.readline()
        if not answer:
            sys.exit(f"worker ended on {line!r} (status {self.proc.wait()})")
        return json.loads(answer)

    def close(self) -> int:
        self.proc.stdin.close()
        return self.proc.wait()


def load_file_module(tree: str, relpath: str, name: str):
    """One file of another tree (e.g. the old rcp_gateway/algorithms/allocation.py) loaded as module
    `name` beside this process' own (registered in sys.modules: dataclasses look their module up;
    a relative import in it resolves in the package its name puts it in)."""
    spec = importlib.util.spec_from_file_location(name, os.path.join(os.path.abspath(tree), relpath))
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def import_tree(tree: str, modules: dict[str, str], packages=("rcp_gateway", "sim_plant")) -> dict:
    """That tree's packages imported afresh ({key: module name}), the other tree's modules staying
    alive out of sys.modules, so that two trees run side by side in one process."""
    for name in [m for m in sys.modules if m.split(".")[0] in packages]:
        del sys.modules[name]
    sys.path.insert(0, tree)
    try:
        pkg = importlib.import_module(packages[0])
        assert pkg.__file__.startswith(tree), pkg.__file__
        return {key: importlib.import_module(name) for key, name in modules.items()}
    finally:
        sys.path.remove(tree)
