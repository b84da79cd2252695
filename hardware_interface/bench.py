"""The CAN codec's speed figures, next to the codec: encode + decode throughput per message type, and the
latencies of a setpoint (send -> a node's decode) and of telemetry (send -> the bridge's store) on
python-can's ``virtual`` bus.

``ava bench`` (:mod:`ava_app.bench`) reports them against their targets; ``benchmarks/can_bench.py`` prints them.
"""

from __future__ import annotations

import threading
import time

import can
import numpy as np

from ava_drake.params import load_assembly
from ava_drake.rotations import rpy_to_rotmat

from .bridge import TelemetryStore
from .codec import Codec

__all__ = ["can_throughput", "setpoint_latency", "telemetry_latency"]


def can_throughput(frames: int = 20000) -> dict[str, float]:
    """Encode + decode round trips per second, per Swarmlink message type (prototype codec)."""

    codec = Codec(load_assembly("prototype"))
    R = rpy_to_rotmat(np.array([0.1, -0.2, 0.3]))
    cases = {
        "ATT_SETPOINT": lambda k: codec.encode_setpoint(1, R, 20.0, k % 16),
        "ATT_TELEM": lambda k: codec.encode_att_telem(1, R, 20.0, k % 16),
        "RATE_TELEM": lambda k: codec.encode_rate_telem(1, np.array([0.1, -0.2, 0.3]), 0, k % 256),
        "HEARTBEAT": lambda k: codec.encode_heartbeat(1, k, 0, 2),
    }
    out = {}
    for name, enc in cases.items():
        t0 = time.perf_counter()
        for k in range(frames):
            codec.decode(enc(k))
        out[name] = frames / (time.perf_counter() - t0)
    return out


def _virtual_link(name: str) -> tuple[Codec, can.BusABC, can.BusABC, np.ndarray]:
    """The prototype's codec, a sender and a receiver on a fresh virtual channel, and a setpoint attitude."""
    codec = Codec(load_assembly("prototype"))
    ch = f"{name}-{id(codec)}"
    tx = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    rx = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    return codec, tx, rx, rpy_to_rotmat(np.array([0.0, 0.0, 0.5]))


def setpoint_latency(samples: int = 5000) -> np.ndarray:
    """Wall time (s) from a setpoint's encode + send until a node's non-blocking drain decoded it."""
    codec, tx, rx, R = _virtual_link("bench-latency")
    lat = np.empty(samples)
    try:
        for k in range(samples):
            t0 = time.perf_counter()
            tx.send(codec.encode_setpoint(1, R, 20.0, k % 16), timeout=0.0)
            codec.decode(rx.recv(timeout=0.0))
            lat[k] = time.perf_counter() - t0
    finally:
        tx.shutdown()
        rx.shutdown()
    return lat


def telemetry_latency(samples: int = 2000) -> np.ndarray:
    """Wall time (s) from a node's telemetry send until the bridge's Notifier thread has stored it."""
    codec, tx, rx, R = _virtual_link("bench-notifier")
    store = TelemetryStore(codec, [1, 2, 3])
    got = threading.Event()

    class Probe(can.Listener):
        def on_message_received(self, msg: can.Message) -> None:
            got.set()

    notifier = can.Notifier(rx, [store, Probe()], timeout=0.001)
    lat = np.empty(samples)
    try:
        for k in range(samples):
            got.clear()
            t0 = time.perf_counter()
            tx.send(codec.encode_att_telem(1, R, 20.0, k % 16), timeout=0.0)
            got.wait(0.1)
            lat[k] = time.perf_counter() - t0
    finally:
        notifier.stop()
        tx.shutdown()
        rx.shutdown()
    return lat
