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
        self._rx: queue.SimpleQueue = queue.SimpleQueue()
        self._reader = threading.Thread(target=self._read, name=f"unixdgram-{channel}", daemon=True)
        self._reader.start()
        super().__init__(channel=channel, **kwargs)

    def _read(self) -> None:
        """Drain the socket into the queue until it is closed (the kernel's own queue is 10 datagrams deep)."""
        while True:
            try:
                raw = self._sock.recv(64)
            except OSError:
                return
            self._rx.put(raw)

    SEND_TIMEOUT = 0.05  # s: how long send waits for a full peer by default

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raw = _pack(msg)
        full = None
        wait = self.SEND_TIMEOUT if timeout is None else timeout
        targets = [p for p in sorted(self._dir.glob("*.sock")) if p != self._path]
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
        return _unpack(raw, self._channel), False

    def shutdown(self) -> None:
        if self._closed:
            return
        self._closed = True
        super().shutdown()
        self._path.unlink(missing_ok=True)
        try:
            self._sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._sock.close()
        self._reader.join(timeout=1.0)
