"""CAN frame timing: bits and seconds a frame occupies the bus, bus load, the most nodes under a limit.

Generic CAN, no protocol in it: Swarmlink's messages and schedule, and the load they make, are in
:mod:`.schedule` (``ava can busload``).

Frame lengths
-------------
Classic CAN (ISO 11898-1; the frame-time model of Davis, Burns, Bril and Lukkien, "Controller Area
Network (CAN) schedulability analysis: Refuted, revisited and revised", Real-Time Systems 35, 2007):
a data frame is SOF 1, identifier 11 (extended: 11 + SRR 1 + IDE 1 + 18), RTR 1, IDE/r1 1, r0 1,
DLC 4, data 8·s, CRC 15, CRC delimiter 1, ACK slot + delimiter 2, EOF 7, plus the 3-bit intermission
before the next frame: ``47 + 8 s`` bits (11-bit ID) or ``67 + 8 s`` (29-bit ID). Bit stuffing covers
SOF to the end of the CRC, ``g + 8 s`` bits with g = 34 (11-bit) or 54 (29-bit); its worst case adds
``floor((g + 8 s − 1) / 4)`` stuff bits (one after the first five equal bits, then one every four).
An 8-byte frame is 111..135 bits (11-bit ID) and 131..160 bits (29-bit ID), as ``DESIGN.md`` §7 says.

CAN FD (ISO 11898-1:2015; the field list of Linux's ``include/linux/can/length.h``, whose
``can_frame_bits()`` gives the same totals): the *arbitration phase*, at the nominal bit rate, is SOF
1, identifier 11 (extended: 11 + SRR 1 + IDE 1 + 18), RRS 1, IDE 1, FDF 1, res 1, BRS 1 = 17 or 36
bits. The *data phase*, at the data bit rate, is ESI 1, DLC 4, data 8·s, stuff count 4, CRC 17
(s <= 16) or 21, and 6 or 7 fixed stuff bits. Back at the nominal rate: CRC delimiter 1, ACK 2, EOF 7,
intermission 3 = 13 bits. Dynamic stuffing covers SOF to the end of the data field (22 or 41 + 8 s
bits), worst case ``floor((L − 1) / 4)`` stuff bits; of those, ``floor((A − 1) / 4)`` (A = 17 or 36)
are counted at the nominal rate and the rest at the data rate. That split is slightly conservative:
it puts a stuff bit that falls right after BRS in the slow phase. The CRC delimiter is counted at
the nominal rate (the rate switches back at its sample point).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from ava_drake.errors import AvaInputError

__all__ = [
    "CLASSIC_DLC_MAX",
    "FD_LENGTHS",
    "DEFAULT_BITRATE",
    "DEFAULT_FD_DATA_BITRATE",
    "DEFAULT_LIMIT",
    "frame_bits",
    "fd_frame_bits",
    "positive_rate",
    "frame_time",
    "bus_load",
    "largest_n",
    "max_nodes",
]

CLASSIC_DLC_MAX = 8
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)  # bytes a CAN FD frame can carry
DEFAULT_BITRATE = 1_000_000.0  # bit/s, nominal (arbitration) rate
DEFAULT_FD_DATA_BITRATE = 2_000_000.0  # bit/s, a conservative CAN FD data rate for common transceivers
DEFAULT_LIMIT = 0.5  # keep the bus under about 50 % (DESIGN.md §7)


# --------------------------------------------------------------------------- frame lengths


def frame_bits(dlc: int, extended: bool, worst_case_stuffing: bool = True) -> int:
    """Bits on the wire of a classic CAN data frame with ``dlc`` (0..8) data bytes, intermission included.

    ``worst_case_stuffing=False`` gives the frame without stuff bits (the shortest it can be).
    """
    if isinstance(dlc, bool) or not isinstance(dlc, int) or not 0 <= dlc <= CLASSIC_DLC_MAX:
        raise AvaInputError(f"dlc = {dlc!r}: a classic CAN frame carries 0..8 bytes")
    g = 54 if extended else 34  # stuffed bits before the data: SOF .. DLC, and the CRC (15)
    bits = (67 if extended else 47) + 8 * dlc
    if worst_case_stuffing:
        bits += (g + 8 * dlc - 1) // 4
    return bits


def fd_frame_bits(data_len: int, extended: bool, worst_case_stuffing: bool = True) -> tuple[int, int]:
    """(bits at the nominal rate, bits at the data rate) of a CAN FD data frame with bit-rate switching.

    ``data_len``: payload bytes, one of :data:`FD_LENGTHS`. Intermission included; the fixed stuff
    bits of the CRC field are always counted, the dynamic ones only with ``worst_case_stuffing``.
    """
    if isinstance(data_len, bool) or data_len not in FD_LENGTHS:
        raise AvaInputError(f"data length = {data_len!r}: a CAN FD frame carries one of {list(FD_LENGTHS)} bytes")
    arbitration = 36 if extended else 17  # SOF .. BRS
    nominal = arbitration + 13  # + CRC delimiter, ACK slot, ACK delimiter, EOF, intermission
    dynamic = arbitration + 5 + 8 * data_len  # SOF .. end of data: + ESI, DLC, data
    crc_field = 4 + (17 + 6 if data_len <= 16 else 21 + 7)  # stuff count, CRC, fixed stuff bits
    data = 5 + 8 * data_len + crc_field
    if worst_case_stuffing:
        stuff = (dynamic - 1) // 4
        stuff_nominal = (arbitration - 1) // 4
        nominal += stuff_nominal
        data += stuff - stuff_nominal
    return nominal, data


def positive_rate(name: str, value: float) -> float:
    """``value`` as a float if it is a finite number > 0, else :class:`~ava_drake.errors.AvaInputError`."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise AvaInputError(f"{name} = {value!r}: must be a finite number > 0")
    return float(value)


def frame_time(
    dlc: int,
    extended: bool = True,
    bitrate: float = DEFAULT_BITRATE,
    *,
    fd: bool = False,
    data_bitrate: float | None = None,
    worst_case_stuffing: bool = True,
) -> float:
    """Seconds one data frame occupies the bus (classic, or CAN FD with ``data_bitrate``, bit/s)."""
    bitrate = positive_rate("bitrate", bitrate)
    if not fd:
        if data_bitrate is not None:
            raise AvaInputError("a data bit rate applies to CAN FD only (set fd=True / --fd)")
        return frame_bits(dlc, extended, worst_case_stuffing) / bitrate
    data_bitrate = positive_rate("data bitrate", DEFAULT_FD_DATA_BITRATE if data_bitrate is None else data_bitrate)
    if data_bitrate < bitrate:
        raise AvaInputError(f"data bitrate {data_bitrate:.0f} bit/s is below the nominal {bitrate:.0f} bit/s")
    nominal, data = fd_frame_bits(dlc, extended, worst_case_stuffing)
    return nominal / bitrate + data / data_bitrate


def bus_load(
    n: int,
    rate_hz: float,
    frames_per_node_per_period: int = 3,
    bitrate: float = DEFAULT_BITRATE,
    *,
    dlc: int = 8,
    extended: bool = True,
    worst_case_stuffing: bool = True,
    heartbeat_hz: float = 1.0,
    central_heartbeat: bool = True,
    fd: bool = False,
    data_bitrate: float | None = None,
) -> float:
    """Fraction of the bus's time (0..) used by ``n`` nodes at ``rate_hz`` with equal-size frames.

    Frames per second: ``n (rate_hz k + heartbeat_hz) + heartbeat_hz`` (the last term the central
    computer's own heartbeat, if ``central_heartbeat``), each of :func:`frame_time`.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise AvaInputError(f"n = {n!r}: must be an integer >= 0")
    rate_hz = positive_rate("rate", rate_hz)
    if isinstance(frames_per_node_per_period, bool) or not isinstance(frames_per_node_per_period, int):
        raise AvaInputError(f"frames per period = {frames_per_node_per_period!r}: must be an integer >= 0")
    if frames_per_node_per_period < 0 or not (math.isfinite(heartbeat_hz) and heartbeat_hz >= 0):
        raise AvaInputError("frames per period and heartbeat rate must be >= 0")
    t = frame_time(dlc, extended, bitrate, fd=fd, data_bitrate=data_bitrate, worst_case_stuffing=worst_case_stuffing)
    frames_per_s = n * (rate_hz * frames_per_node_per_period + heartbeat_hz)
    if central_heartbeat:
        frames_per_s += heartbeat_hz
    return frames_per_s * t


def largest_n(load_of: Callable[[int], float], limit: float) -> int:
    """Largest n >= 0 with load_of(n) <= limit, for load_of affine and increasing in n."""
    if not (math.isfinite(limit) and limit > 0):
        raise AvaInputError(f"limit = {limit!r}: must be a bus fraction > 0")
    base = load_of(0)
    per_node = load_of(1) - base
    if base > limit:
        return 0
    if per_node <= 0:
        raise AvaInputError("each node adds no load: the number of nodes is unbounded")
    n = int((limit - base) / per_node)
    while load_of(n + 1) <= limit:  # floating point: settle the boundary exactly
        n += 1
    while n > 0 and load_of(n) > limit:
        n -= 1
    return n


def max_nodes(rate_hz: float, frames_per_period: int = 3, limit: float = DEFAULT_LIMIT, **kwargs: Any) -> int:
    """Largest n with ``bus_load(n, rate_hz, frames_per_period, **kwargs) <= limit``.

    Not capped at the 127 node IDs a 7-bit node field allows (compare with ``NODE_ID_MAX``).
    """
    return largest_n(lambda n: bus_load(n, rate_hz, frames_per_period, **kwargs), limit)
