"""Lockstep speed-ups that must not change a bit (issue 14): each is compared here with the
plain way it replaces."""
import numpy as np
import pytest

from rcp_gateway.evaluation import metrics
from rcp_gateway.lockstep.simulate import simulate
from sim_plant.command_source import CommandSourceMonitor


def test_distances_to_polyline_same_bits_as_one_call_per_point(monkeypatch):
    rng = np.random.default_rng(1)
    for trial in range(120):
        n_seg, n_pts = int(rng.integers(1, 200)), int(rng.integers(1, 150))
        xs, ys = np.cumsum(rng.normal(size=n_seg)), np.cumsum(rng.normal(size=n_seg))
        if trial % 5 == 0:
            xs[::7], ys[::7] = xs[0], ys[0]            # repeated points: segments of length 0
        if trial % 11 == 0:
            xs[3 % n_seg] = np.nan
        px, py = 10 * rng.normal(size=n_pts), 10 * rng.normal(size=n_pts)
        if trial % 13 == 0:
            px[0] = np.nan
        monkeypatch.setattr(metrics, "_GRID", int(rng.choice([1 << 18, 64, 7])))   # blocks of rows
        one_by_one = np.array([metrics._distance_to_polyline(float(a), float(b), xs, ys) for a, b in zip(px, py)])
        assert metrics._distances_to_polyline(px, py, xs, ys).tobytes() == one_by_one.tobytes()


def _run(listen=True, **kw):
    frames = []
    listeners = (lambda m: frames.append((m.arbitration_id, bytes(m.data), m.timestamp)),) if listen else ()
    r = simulate("sine-with-dwell", "yaw-rate", maneuver_params={"amplitude_deg": 270.0},
                 bus_listeners=listeners, **kw)
    return r, frames


def _same_run(a, b):
    assert a.truth.keys() == b.truth.keys() and a.gateway.keys() == b.gateway.keys()
    for k in a.truth:
        assert a.truth[k].tobytes() == b.truth[k].tobytes(), k
    for k in a.gateway:
        assert a.gateway[k].tobytes() == b.gateway[k].tobytes(), k
    da, db = a.to_dict(), b.to_dict()
    da.pop("timing"), db.pop("timing")
    assert da == db


def test_deferred_plant_steps_same_as_a_step_per_tick():
    """Without tick hooks the node runs the plant's steps of idle ticks later, in one call; a
    hook that does nothing makes it step every tick: frames and truth must be the same. Without
    listeners either, the clock calls the node directly."""
    deferred, f1 = _run()
    eager, f2 = _run(tick_hooks=(lambda t, node, gw: None,))
    assert f1 == f2 and len(f1) > 5000
    _same_run(deferred, eager)
    direct, _ = _run(listen=False)
    _same_run(direct, eager)


def test_e2e_crc_from_its_seed_is_the_crc():
    import os
    import random
    from rcp_gateway.wire.codec import _crc_seed, _e2e_crc, _e2e_crc_from
    rng = random.Random(1)
    for _ in range(5000):
        frame_id, n = rng.randrange(0x800), rng.randrange(1, 9)
        data, k = os.urandom(n), rng.randrange(n)
        assert _e2e_crc_from(_crc_seed(frame_id), data, k) == _e2e_crc(frame_id, data, k)


class _PlainMonitor(CommandSourceMonitor):
    """check() without the shortcut for a check on unchanged queues."""
    def check(self, t):
        self._settled = False
        return super().check(t)


@pytest.mark.parametrize("seed", range(6))
def test_command_source_check_shortcut_changes_nothing(seed):
    rng = np.random.default_rng(seed)
    a, b = CommandSourceMonitor(0.005), _PlainMonitor(0.005)
    counter = 0
    for k in range(4000):
        t = k * 1e-3
        events = []
        if rng.random() < 0.25:
            events.append(("command", (float(rng.integers(0, 3)),) * 4 + (1,)))
        if rng.random() < 0.2:
            counter = (counter + int(rng.integers(1, 3))) % 65536
            events.append(("status", counter))
        for kind, arg in events:
            for m in (a, b):
                getattr(m, kind)(arg, t)
            assert a.check(t) == b.check(t)
        assert a.check(t) == b.check(t)
        assert (a.ambiguous, a.duplicates, a.conflict_cycles) == (b.ambiguous, b.duplicates, b.conflict_cycles)
    assert [e.to_dict() for e in a.episodes] == [e.to_dict() for e in b.episodes]
    assert a.episodes, "the random traffic should have made the source ambiguous at least once"


def test_codec_builds_the_same_message_and_frame_as_the_constructors():
    import can
    from rcp_gateway.wire import codec as C
    fields = [f for f in can.Message.__slots__ if f != "__weakref__"]
    for frame_id, data, ts in ((0x3A0, bytes(range(8)), 0.005), (0x0C0, b"", 0.0), (0x7FF, b"\xff" * 8, 12.25)):
        a = can.Message(arbitration_id=frame_id, is_extended_id=False, data=data, timestamp=ts)
        b = C._data_frame(frame_id, data, ts)
        assert type(a) is type(b) and a.equals(b)
        assert [(type(getattr(a, f)), getattr(a, f)) for f in fields] == [(type(getattr(b, f)), getattr(b, f)) for f in fields]
    f = C._frame("SAS_Steering", 0xC0, {"x": 1.0}, 0.01)
    g = C.Frame("SAS_Steering", 0xC0, {"x": 1.0}, 0.01)
    assert f == g and repr(f) == repr(g) and vars(f) == vars(g)
    with pytest.raises(AttributeError):
        f.name = "other"     # still frozen
