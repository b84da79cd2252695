"""The hardware loop's timing at 256 Hz on this machine: lateness p50 / p99 / max and the share of each period used.

    python benchmarks/hardware_loop.py [--duration S] [--stall-ms MS]

Runs the hardware-mode diagram (``plant="can"``, ``sil=False``: the CAN bridge, the TLC, the allocator, the
recorder; a payload-state source that holds the initial state, no nodes on a ``virtual`` bus) through
``hardware_interface.realtime.DeadlineLoop`` on the real monotonic clock, optionally with one injected stall,
and prints the loop's statistics. The issue's headroom target: the loop uses at most 20 % of each period here,
so that a Jetson Nano, about 3-5x slower, keeps a margin.
"""

from __future__ import annotations

import argparse
import time

from pydrake.systems.analysis import Simulator

from ava_drake.params import load_assembly
from ava_drake.scenarios import load_scenario
from diagrams.builder import build_diagram
from diagrams.can_plant import PayloadStateSource
from hardware_interface.realtime import DeadlineLoop

PERIOD = 1.0 / 256.0  # s


class HeldState(PayloadStateSource):
    def read(self):  # noqa: ANN201
        return None


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=10.0, help="s of wall time")
    ap.add_argument("--stall-ms", type=float, default=100.0, help="one stall injected at 1 s (0: none)")
    args = ap.parse_args()
    asm, sc = load_assembly("prototype"), load_scenario("hover")
    ava = build_diagram(
        asm, sc, plant="can",
        # no supervisor: with no nodes on the bus it would never arm, and no setpoint would go out
        plant_options={"sil": False, "interface": "virtual", "channel": "hardware-loop-bench", "supervisor": False,
                       "state_source": HeldState(PERIOD, sc.initial_payload_state())},
    )  # fmt: skip
    sim = Simulator(ava.diagram)
    sim.Initialize()
    loop = DeadlineLoop(sim, PERIOD)
    bridge = ava.plant.systems["bridge"]
    sent: list[int] = []

    def on_period(k: int, t: float) -> bool:
        sent.append(bridge.sent)
        if args.stall_ms > 0 and k == 256:
            time.sleep(args.stall_ms / 1e3)
        return False

    st = loop.run(args.duration, on_period)
    ava.close()
    s = st.summary()
    per = [b - a for a, b in zip([0, *sent[:-1]], sent, strict=True)]
    print(f"hardware loop at {1 / PERIOD:g} Hz for {args.duration:g} s (prototype, TLC, no nodes on a virtual bus)")
    print(f"  periods run {s['periods_run']}, skipped {s['periods_skipped']} in {s['skips']} skip(s)")
    print(f"  lateness p50 / p99 / max: {s['lateness_p50_ms']:.3f} / {s['lateness_p99_ms']:.3f} / "
          f"{s['lateness_max_ms']:.3f} ms")  # fmt: skip
    print(f"  work p50 / p99 / max: {s['work_p50_ms']:.3f} / {s['work_p99_ms']:.3f} / {s['work_max_ms']:.3f} ms")
    print(f"  share of the period used p50 / p99: {100 * s['work_share_p50']:.1f} % / {100 * s['work_share_p99']:.1f} %"
          f" (target <= 20 %)")  # fmt: skip
    print(f"  frames sent per period: max {max(per)} (3 setpoints; 4 with the 1 Hz heartbeat)")
    for label, count in st.histogram():
        print(f"    lateness {label:>12}: {count}")


if __name__ == "__main__":
    main()
