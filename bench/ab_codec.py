"""A/B of the codec alone: two source trees, alternating, in subprocesses.

    python bench/ab_codec.py OLD_TREE [NEW_TREE] [--pairs 4] [--rounds 7]

Each subprocess imports one tree, records the frames of one lockstep run (Sine with Dwell
270 deg, lateral-force ESC, 10 s: ~12 500 frames, every ID of the loop), then times, best
of `--rounds` over all of them: `Codec.decode` of every frame (what the gateway and the
plant node do with each frame they take), and `Codec.message` of every frame's decoded
values (what the node and the gateway do to send it). Per frame, in microseconds of CPU
(`time.process_time`). The decoded values and the encoded bytes are hashed: both trees must
give the same digest. Old and new alternate so that both see the same minutes of a shared
machine.
"""
from __future__ import annotations

import argparse
import sys

from ab_common import add_tree_args, load_average, run_pairs, trees_of, worker_prelude

RUN = worker_prelude() + r'''
import hashlib, json, time
from rcp_gateway.lockstep.simulate import simulate
from rcp_gateway.wire.codec import Codec
rounds = int(sys.argv[2])
msgs = []
simulate("sine-with-dwell", "lateral-force", maneuver_params={"amplitude_deg": 270.0, "duration": 10.0},
         bus_listeners=(msgs.append,))
codec = Codec()
names = [codec.frame_name(m.arbitration_id) for m in msgs]
values = [codec.decode(m).values for m in msgs]
h = hashlib.sha256()
for m, v in zip(msgs, values):
    h.update(repr(sorted(v.items())).encode()); h.update(bytes(codec.message(codec.frame_name(m.arbitration_id), v, m.timestamp).data))
dec, enc = [], []
clock = time.process_time
for _ in range(rounds):
    decode = codec.decode
    c0 = clock()
    for m in msgs:
        decode(m)
    dec.append((clock() - c0) / len(msgs))
    message = codec.message
    c0 = clock()
    for n, v, m in zip(names, values, msgs):
        message(n, v, m.timestamp)
    enc.append((clock() - c0) / len(msgs))
print(json.dumps({"decode_us": 1e6 * min(dec), "message_us": 1e6 * min(enc), "frames": len(msgs),
                  "digest": h.hexdigest()[:16]}))
'''


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_tree_args(ap)
    ap.add_argument("--pairs", type=int, default=4)
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args()
    print(f"load average before: {load_average()}")
    print("pair | decode us/frame old -> new (ratio) | message us/frame old -> new (ratio) | digests")

    def pair_done(i, got):
        a, b = got["old"], got["new"]
        same = "same" if a["digest"] == b["digest"] else "DIFFERENT"
        print(f"{i + 1} | {a['decode_us']:.2f} -> {b['decode_us']:.2f} ({b['decode_us'] / a['decode_us']:.3f}) | "
              f"{a['message_us']:.2f} -> {b['message_us']:.2f} ({b['message_us'] / a['message_us']:.3f}) | {same} "
              f"({a['frames']} frames)", flush=True)
    run_pairs(RUN, trees_of(args), args.pairs, argv=[args.rounds], pair_done=pair_done)
    print(f"load average after: {load_average()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
