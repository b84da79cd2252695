"""A CAN bus between processes on one machine: Unix datagram sockets, a python-can interface plugin.

python-can's ``virtual`` bus is in-process, ``udp_multicast`` leaves the machine (DESIGN.md §7), and this machine
has no ``vcan`` kernel module, so the central stack and the emulated nodes meet here: ``can.Bus(interface=
"unixdgram", channel="NAME")`` (registered in ``pyproject.toml`` under ``can.interface``).

Each bus on a channel binds one datagram socket in the channel's directory (``$XDG_RUNTIME_DIR`` or the temp
directory, ``ava-can-<NAME>/``); :meth:`send` writes the frame to every other socket there, as a CAN bus
delivers every frame to every node. Unix datagram sockets are reliable and keep one sender's order, as CAN does.
A peer that died (its socket refuses) is removed and counted in ``dead_peers``. The kernel queues only
``net.unix.max_dgram_qlen`` datagrams per socket (10 by default), so each bus drains its socket continuously into
its own queue with a reader thread, and :meth:`send` waits up to its ``timeout`` (default 0.05 s) for a full peer
to make room; a peer still full then makes it raise ``CanOperationError`` after the other peers got the frame, as
python-can's virtual bus does with a full queue. ``receive_own_messages`` is honoured. Shutting down twice is
safe.
"""

from __future__ import annotations

import errno
import json
import math
import os
import queue
import re
import socket
import struct
import tempfile
import threading
import time
import uuid
from pathlib import Path

import can

_FRAME = struct.Struct("<dIBBB8s")  # timestamp, arbitration id, flags, dlc, channel-free padding, data
_HEAD = struct.Struct("<dIB")  # the frame's first fields: what the filters look at
_EXT, _RTR, _ERR, _FD = 1, 2, 4, 8
_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


def channel_dir(channel: str) -> Path:
    """The directory holding the sockets of ``channel`` (created if missing)."""
    if not isinstance(channel, str) or not _NAME.match(channel):
        raise ValueError(
            f"unixdgram channel {channel!r}: use 1-64 letters, digits, '_', '-' or '.' (it names a directory)"
        )
    base = Path(os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir())
    d = base / f"ava-can-{channel}"
    d.mkdir(mode=0o700, exist_ok=True)
    return d


def _pack(msg: can.Message) -> bytes:
    flags = (_EXT if msg.is_extended_id else 0) | (_RTR if msg.is_remote_frame else 0)
    flags |= (_ERR if msg.is_error_frame else 0) | (_FD if msg.is_fd else 0)
    data = bytes(msg.data)[:8]
    return _FRAME.pack(time.time(), msg.arbitration_id, flags, msg.dlc, 0, data.ljust(8, b"\0"))


def _unpack(raw: bytes, channel: str) -> can.Message:
    ts, aid, flags, dlc, _, data = _FRAME.unpack(raw)
    return can.Message(
        timestamp=ts, arbitration_id=aid, is_extended_id=bool(flags & _EXT), is_remote_frame=bool(flags & _RTR),
        is_error_frame=bool(flags & _ERR), dlc=dlc, data=data[: min(dlc, 8)], channel=channel, is_rx=True,
    )  # fmt: skip


class UnixDatagramBus(can.BusABC):
    """``interface="unixdgram"``: every bus on a ``channel`` sees every other's frames (see the module docstring)."""

    def __init__(self, channel: str = "ava", receive_own_messages: bool = False, **kwargs):  # noqa: ANN003
        self._dir = channel_dir(channel)
        self.channel_info = f"unixdgram:{channel}"
        self._channel = channel
        self._own = receive_own_messages
        self._path = self._dir / f"{os.getpid()}-{uuid.uuid4().hex[:8]}.sock"
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(str(self._path))
        self.dead_peers = 0
        self._closed = False
        self._peers: list[tuple[Path, list | None]] = []  # peers' sockets and their published filters
        self._peers_at = -math.inf  # monotonic time the peer list was read
        self._kernel_filters: list[tuple[int, int, bool | None]] | None = None  # (id, mask, extended); None: all
        self.filtered = 0  # frames the reader dropped for the filters, as SocketCAN's kernel would
        self._rx: queue.SimpleQueue = queue.SimpleQueue()
        self._reader = threading.Thread(target=self._read, name=f"unixdgram-{channel}", daemon=True)
        self._reader.start()
        super().__init__(channel=channel, **kwargs)

    def _read(self) -> None:
        """Drain the socket into the queue until it is closed (the kernel's own queue is 10 datagrams deep),
        dropping the frames the filters refuse, as SocketCAN does in the kernel (error frames always pass)."""
        while True:
            try:
                raw = self._sock.recv(64)
            except OSError:
                return
            flt = self._kernel_filters
            if flt is not None and len(raw) == _FRAME.size:
                _, aid, flags = _HEAD.unpack_from(raw)
                ext = bool(flags & _EXT)
                if not flags & _ERR and not any(
                    (aid & mask) == (fid & mask) and (want is None or want == ext) for fid, mask, want in flt
                ):
                    self.filtered += 1
                    continue
            self._rx.put(raw)

    def _apply_filters(self, filters) -> None:  # noqa: ANN001 - python-can's CanFilters
        """python-can's ``set_filters``: applied before the frame reaches the process, as SocketCAN applies them in
        the kernel, so a non-blocking drain never stops at a refused frame. They are also published beside the
        socket (``<socket>.filters``), so a sender skips a peer that would refuse the frame: the same delivery,
        without waking the peer's reader for every other node's telemetry."""
        flt_path = self._path.with_name(self._path.name + ".filters")
        if not filters:
            self._kernel_filters = None
            flt_path.unlink(missing_ok=True)
            return
        self._kernel_filters = [(int(f["can_id"]), int(f["can_mask"]), f.get("extended")) for f in filters]
        tmp = flt_path.with_name(flt_path.name + ".tmp")
        tmp.write_text(json.dumps(self._kernel_filters))
        os.replace(tmp, flt_path)

    SEND_TIMEOUT = 0.05  # s: how long send waits for a full peer by default
    PEER_REFRESH = 0.1  # s: how often send re-reads the channel's directory for peers that joined

    def _targets(self, aid: int, ext: bool, err: bool) -> list[Path]:
        now = time.monotonic()
        if now - self._peers_at > self.PEER_REFRESH:
            peers = []
            for p in sorted(self._dir.glob("*.sock")):
                if p == self._path:
                    continue
                try:
                    flt = [tuple(f) for f in json.loads(p.with_name(p.name + ".filters").read_text())]
                except (OSError, ValueError):
                    flt = None  # none published (or being rewritten): deliver everything, it filters itself
                peers.append((p, flt))
            self._peers = peers
            self._peers_at = now
        return [
            p
            for p, flt in self._peers
            if flt is None
            or err
            or any((aid & mask) == (fid & mask) and (want is None or want == ext) for fid, mask, want in flt)
        ]

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raw = _pack(msg)
        full = None
        wait = self.SEND_TIMEOUT if timeout is None else timeout
        targets = self._targets(msg.arbitration_id, msg.is_extended_id, msg.is_error_frame)
        if self._own:
            targets.append(self._path)
        for peer in targets:
            deadline = time.monotonic() + wait
            while True:
                try:
                    self._sock.sendto(raw, socket.MSG_DONTWAIT, str(peer))
                    break
                except (ConnectionRefusedError, FileNotFoundError):  # the peer died: its socket file is left
                    self.dead_peers += 1
                    peer.unlink(missing_ok=True)
                    self._peers_at = -math.inf  # re-read the peers at the next send
                    break
                except OSError as e:
                    if e.errno not in (errno.EAGAIN, errno.ENOBUFS):
                        raise can.CanOperationError(f"unixdgram send to {peer.name}: {e}") from e
                    if time.monotonic() >= deadline:
                        full = e
                        break
                    time.sleep(0.0005)
        if full is not None:
            raise can.CanOperationError(f"unixdgram: a peer's receive queue stayed full for {wait} s ({full})")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            raw = self._rx.get(timeout=timeout) if timeout is None or timeout > 0 else self._rx.get_nowait()
        except queue.Empty:
            return None, False
        if len(raw) != _FRAME.size:
            raise can.CanOperationError(f"unixdgram: a datagram of {len(raw)} bytes is not a frame ({_FRAME.size})")
        return _unpack(raw, self._channel), self._kernel_filters is not None

    def shutdown(self) -> None:
        if self._closed:
            return
        self._closed = True
        super().shutdown()
        self._path.unlink(missing_ok=True)
        self._path.with_name(self._path.name + ".filters").unlink(missing_ok=True)
        try:
            self._sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._sock.close()
        self._reader.join(timeout=1.0)
