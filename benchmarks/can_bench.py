"""CAN figures: bus load at the chosen rates, the largest assembly at <= 50 %, codec throughput,
and the setpoint latency through the bridge.

Usage: python benchmarks/can_bench.py [--frames 20000] [--json OUT.json]

- bus load for the prototype (n = 3) at the SIL's 256 Hz and at 128 Hz, classic CAN 1 Mbit/s,
  worst-case stuffing, 3 frames per node per period plus 1 Hz heartbeats; and the largest n;
- encode + decode throughput per message type (frames/s);
- setpoint latency: wall time from the bridge's setpoint send (inside its Drake event) until an
  emulated node's non-blocking drain has decoded it, over python-can's virtual bus, and the
  Notifier path's latency from a telemetry send to the bridge's store (median, p99).

The codec and latency measurements are ``hardware_interface.bench``'s (``ava bench`` reports them with targets).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from ava_drake.params import load_assembly
from hardware_interface.bench import can_throughput, setpoint_latency, telemetry_latency
from hardware_interface.can_timing import max_nodes
from hardware_interface.schedule import swarmlink_load


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    asm = load_assembly("prototype")
    out: dict = {"bus": {}}
    for rate in (256.0, 128.0):
        load = swarmlink_load(asm.n, rate)
        out["bus"][f"{rate:g} Hz"] = {"load_n3": load, "max_n_at_50pct": max_nodes(rate, 3)}
    out["throughput_frames_per_s"] = can_throughput(args.frames)
    sp = setpoint_latency(5000) * 1e6
    nt = telemetry_latency(2000) * 1e6
    out["setpoint_send_to_decoded_us"] = {"median": float(np.median(sp)), "p99": float(np.percentile(sp, 99))}
    out["telemetry_notifier_us"] = {"median": float(np.median(nt)), "p99": float(np.percentile(nt, 99))}
    print("Swarmlink on classic CAN, 1 Mbit/s, worst-case stuffing (160 bits / frame), 3 frames per node per period")
    for k, v in out["bus"].items():
        print(f"  {k}: bus load at n = 3 {100 * v['load_n3']:.1f} %, largest n at <= 50 %: {v['max_n_at_50pct']}")
    print("  encode + decode throughput (frames/s): "
          + ", ".join(f"{k} {v:,.0f}" for k, v in out["throughput_frames_per_s"].items()))  # fmt: skip
    sp_, nt_ = out["setpoint_send_to_decoded_us"], out["telemetry_notifier_us"]
    print(f"  setpoint latency, bridge send -> node decoded (virtual bus): median {sp_['median']:.0f} us, "
          f"p99 {sp_['p99']:.0f} us")  # fmt: skip
    print(f"  telemetry latency, node send -> bridge store via Notifier thread: median {nt_['median']:.0f} us, "
          f"p99 {nt_['p99']:.0f} us")  # fmt: skip
    print("  (in the SIL loop the node acts on a setpoint half a bridge period, 1.95 ms, after it was sent)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
