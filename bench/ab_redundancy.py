"""RedundancyCheck.step of another checkout's runtime/redundancy.py against this one's, on the same
recorded inputs (lockstep SwD 270 deg, lateral-force ESC, 2001 cycles), alternating 15 times in
one process: median per step. The module imports only the standard library, so both load side by side.

    git archive REV | tar -x -C /tmp/old && python bench/ab_redundancy.py /tmp/old
"""
import statistics, sys, time
from ab_common import load1, load_file_module
old = load_file_module(sys.argv[1], "rcp_gateway/runtime/redundancy.py", "old_red")
from rcp_gateway.runtime import redundancy as new
from rcp_gateway.lockstep.simulate import simulate
calls, params = [], []
orig = new.RedundancyCheck.step
def rec(self, *a):
    calls.append(a); params.append(self.p)
    return orig(self, *a)
new.RedundancyCheck.step = rec
simulate("sine-with-dwell", "lateral-force", maneuver_params={"amplitude_deg": 270.0, "duration": 10.0})
new.RedundancyCheck.step = orig
P = params[0]
Pold = old.RedundancyParams(**{f: getattr(P, f) for f in P.__dataclass_fields__})
def run(mod, p):
    c = mod.RedundancyCheck(p); t0 = time.perf_counter()
    for a in calls:
        c.step(*a)
    return (time.perf_counter() - t0) / len(calls) * 1e6
res = {"old": [], "new": []}
for _ in range(15):
    res["old"].append(run(old, Pold)); res["new"].append(run(new, P))
o, n = statistics.median(res["old"]), statistics.median(res["new"])
print(f"{len(calls)} steps x 15 alternating runs, load {load1():.2f}: RedundancyCheck.step "
      f"old {o:.1f} us, new {n:.1f} us per step ({(o - n) / o:.0%} less); best old {min(res['old']):.1f} new {min(res['new']):.1f}")
