"""The MAVLink byte stream to and from the FMU: transports, a resynchronising framer, and :class:`MavlinkLink`.

**Connections.** :func:`open_transport` takes

- a serial device path (``"/dev/ttyACM0"``, optionally ``"/dev/ttyACM0:921600"`` or ``",921600"``; any path of
  a character device, e.g. a pty's ``/dev/pts/N``): opened here non-blocking and raw (termios, no pyserial);
- an ``int`` file descriptor (not owned: the caller closes it);
- any other pymavlink connection string (``"udpin:0.0.0.0:14550"``, ``"tcp:host:5760"``, ...), or an open
  ``mavutil.mavfile``: its raw bytes (``mavfile.recv``) go through the same framer.

**Framing.** :class:`MavlinkFramer` finds frames itself and lets pymavlink (``MAVLink.decode``: header, length,
CRC with the message's CRC_EXTRA) judge each one. On any failure it skips one byte and looks for the next
start marker, so a corrupted frame or junk that happens to contain a marker costs at most the bytes it claims
(≤ 280) of delay, never a good frame after it. pymavlink's own robust parser drops the whole claimed length
instead, which can swallow the good frame that follows. A frame whose message id the dialect does not know
cannot have its CRC checked and is treated as junk too. Signed frames are accepted without checking the
signature (no key is configured). Every byte is accounted for: ``bytes_in == bytes_in_frames +
bytes_discarded + bytes_pending``; bad frames are counted by reason (``crc``, ``unknown_msgid``,
``incompat_flags``, ``decode``).

**The link.** :class:`MavlinkLink` reads (a reader thread, or :meth:`MavlinkLink.poll` from a system's update:
both non-blocking for the caller), hands each decoded message to the :class:`Inbox` of every subscriber of its
type, and counts the rest (``unused`` by type, ``other_system``). :meth:`MavlinkLink.send` packs a message and
writes it without blocking (a bounded transmit buffer; whole frames are dropped, and counted, when it is
full). Nothing it reads ever raises: read errors are counted, and the end of the stream (EOF, EIO) ends the
reader and sets ``closed``.
"""

from __future__ import annotations

import errno
import os
import re
import select
import stat
import termios
import threading
import time
from collections import deque
from collections.abc import Iterable
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from ava_drake.errors import AvaInputError

from ..link import RejectCounter
from .errors import LinkClosedError

__all__ = [
    "Transport",
    "FdTransport",
    "MavfileTransport",
    "open_transport",
    "set_raw",
    "MavlinkFramer",
    "Inbox",
    "MavlinkLink",
    "MAX_FRAME_LEN",
]

MAX_FRAME_LEN = 10 + 255 + 2 + 13  # v2 header, payload, CRC, signature


class Transport:
    """Non-blocking byte I/O: :meth:`read` returns ``b""`` when nothing is waiting, :meth:`write` the number of
    bytes taken (0 when the device is full); the end of the stream raises :class:`LinkClosedError`."""

    def read(self, n: int) -> bytes:  # pragma: no cover - interface
        raise NotImplementedError

    def write(self, data: bytes | bytearray) -> int:  # pragma: no cover - interface
        raise NotImplementedError

    def fileno(self) -> int | None:
        """A descriptor to ``select`` on, or None (then the reader thread sleeps between reads)."""
        return None

    def close(self) -> None:
        pass


def set_raw(fd: int, baud: int | None = None) -> None:
    """Raw 8N1 on a tty: no echo, no line editing, no CR/NL mapping, no XON/XOFF (all of which corrupt a
    binary stream); ``baud`` if given (a no-op on a pty). Use it on a descriptor opened ``O_NONBLOCK``."""
    attr = termios.tcgetattr(fd)
    iflag, oflag, cflag, lflag, ispeed, ospeed, cc = attr
    iflag &= ~(
        termios.IGNBRK | termios.BRKINT | termios.PARMRK | termios.ISTRIP | termios.INLCR | termios.IGNCR
        | termios.ICRNL | termios.IXON | termios.IXOFF | termios.IXANY | termios.INPCK
    )  # fmt: skip
    oflag &= ~termios.OPOST
    lflag &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
    cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB)
    cflag |= termios.CS8 | termios.CREAD | termios.CLOCAL
    cc = list(cc)
    # VMIN 1 with O_NONBLOCK: an empty read is EAGAIN, and 0 bytes means a hang-up (with VMIN 0 a read of
    # nothing returns 0 bytes too, and the end of the stream could not be told apart)
    cc[termios.VMIN] = 1
    cc[termios.VTIME] = 0
    if baud is not None:
        speed = getattr(termios, f"B{int(baud)}", None)
        if speed is None:
            raise AvaInputError(f"baud = {baud!r}: not a termios speed on this system (e.g. 57600, 115200, 921600)")
        ispeed = ospeed = speed
    termios.tcsetattr(fd, termios.TCSANOW, [iflag, oflag, cflag, lflag, ispeed, ospeed, cc])


class FdTransport(Transport):
    """A file descriptor (a serial port or one end of a pty), non-blocking; closed here only if ``owns``."""

    def __init__(self, fd: int, owns: bool = False):
        self.fd = fd
        self.owns = owns
        os.set_blocking(fd, False)

    def read(self, n: int) -> bytes:
        try:
            data = os.read(self.fd, n)
        except BlockingIOError:
            return b""
        except OSError as e:
            if e.errno in (errno.EIO, errno.EBADF, errno.ENXIO):
                raise LinkClosedError(f"fd {self.fd}: {e.strerror} (the other end is gone)") from e
            raise
        if not data:
            raise LinkClosedError(f"fd {self.fd}: end of file")
        return data

    def write(self, data: bytes | bytearray) -> int:
        try:
            return os.write(self.fd, data)
        except BlockingIOError:
            return 0

    def fileno(self) -> int | None:
        return self.fd

    def close(self) -> None:
        if self.owns and self.fd >= 0:
            fd, self.fd = self.fd, -1
            os.close(fd)


class MavfileTransport(Transport):
    """A pymavlink connection (``mavutil.mavfile``: UDP, TCP, ...) read and written as raw bytes."""

    def __init__(self, conn: Any, owns: bool = True):
        self.conn = conn
        self.owns = owns

    def read(self, n: int) -> bytes:
        data = self.conn.recv(n)
        return bytes(data, "latin-1") if isinstance(data, str) else bytes(data or b"")

    def write(self, data: bytes | bytearray) -> int:
        self.conn.write(bytes(data))
        return len(data)

    def fileno(self) -> int | None:
        fd = getattr(self.conn, "fd", None)
        return fd if isinstance(fd, int) and fd >= 0 else None

    def close(self) -> None:
        if self.owns and self.conn is not None:
            conn, self.conn = self.conn, None
            conn.close()


_DEVICE_BAUD = re.compile(r"^(/.+?)[:,](\d+)$")


def _is_char_device(path: str) -> bool:
    try:
        return stat.S_ISCHR(os.stat(path).st_mode)
    except OSError:
        return False


def open_transport(connection: str | int | Transport | Any, baud: int | None = 921600) -> Transport:
    """A :class:`Transport` for a device path, an fd, a pymavlink connection string or an open ``mavfile``
    (see the module docstring). A device path is opened ``O_RDWR | O_NOCTTY | O_NONBLOCK`` and set raw."""
    if isinstance(connection, Transport):
        return connection
    if isinstance(connection, bool):
        raise AvaInputError(f"connection = {connection!r}: give a device path, an fd or a pymavlink string")
    if isinstance(connection, int):
        return FdTransport(connection, owns=False)
    if isinstance(connection, str):
        device, dev_baud = connection, baud
        m = _DEVICE_BAUD.match(connection)
        if m and not _is_char_device(connection):
            device, dev_baud = m.group(1), int(m.group(2))
        if device.startswith("/dev/") or _is_char_device(device):
            try:
                fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
            except OSError as e:
                raise AvaInputError(f"connection = {connection!r}: cannot open the serial device ({e.strerror})") from e
            try:
                if os.isatty(fd):
                    set_raw(fd, dev_baud)
            except BaseException:
                os.close(fd)
                raise
            return FdTransport(fd, owns=True)
        try:
            conn = mavutil.mavlink_connection(connection, baud=baud or 115200, autoreconnect=True)
        except Exception as e:  # noqa: BLE001 - pymavlink raises many kinds; the user gets one clear error
            raise AvaInputError(f"connection = {connection!r}: pymavlink cannot open it ({e})") from e
        return MavfileTransport(conn, owns=True)
    if hasattr(connection, "recv") and hasattr(connection, "write"):
        return MavfileTransport(connection, owns=False)
    raise AvaInputError(f"connection = {connection!r}: give a device path, an fd or a pymavlink connection string")


class MavlinkFramer:
    """Bytes in, decoded pymavlink messages out; resynchronises one byte at a time (module docstring).

    Counters: ``bytes_in``, ``bytes_in_frames`` (in good frames), ``bytes_discarded`` (junk and the first byte
    of every bad frame), :attr:`bytes_pending` (buffered: an incomplete frame, or a claimed one still being
    read), ``frames`` (good frames), ``bad`` (by reason).
    """

    def __init__(self, dialect: Any = mavlink2):
        self.dialect = dialect
        self._known = dialect.mavlink_map
        self._mav = dialect.MAVLink(None)
        self._buf = bytearray()
        self.bytes_in = 0
        self.bytes_in_frames = 0
        self.bytes_discarded = 0
        self.frames = 0
        self.bad: dict[str, int] = {}

    @property
    def bytes_pending(self) -> int:
        return len(self._buf)

    @property
    def bad_frames(self) -> int:
        return sum(self.bad.values())

    def _reject(self, reason: str) -> None:
        self.bad[reason] = self.bad.get(reason, 0) + 1
        self.bytes_discarded += 1  # the marker byte; the scan goes on from the next one

    def feed(self, data: bytes | bytearray) -> list:
        """Append ``data``; return the messages completed by it, in stream order."""
        self.bytes_in += len(data)
        buf = self._buf
        buf += data
        out = []
        i, n = 0, len(buf)
        v1, v2 = self.dialect.PROTOCOL_MARKER_V1, self.dialect.PROTOCOL_MARKER_V2
        while i < n:
            a, b = buf.find(v2, i), buf.find(v1, i)
            j = a if b < 0 else b if a < 0 else min(a, b)
            if j < 0:
                self.bytes_discarded += n - i
                i = n
                break
            self.bytes_discarded += j - i
            i = j
            if n - i < 3:
                break  # need the length and the flags
            plen = buf[i + 1]
            if buf[i] == v2:
                flags = buf[i + 2]
                if flags & ~self.dialect.MAVLINK_IFLAG_SIGNED:
                    self._reject("incompat_flags")
                    i += 1
                    continue
                total = 10 + plen + 2 + (13 if flags & self.dialect.MAVLINK_IFLAG_SIGNED else 0)
                if n - i < total:
                    break
                msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
            else:
                total = 6 + plen + 2
                if n - i < total:
                    break
                msgid = buf[i + 5]
            if msgid not in self._known:
                self._reject("unknown_msgid")
                i += 1
                continue
            try:
                m = self._mav.decode(bytearray(buf[i : i + total]))
            except self.dialect.MAVError as e:
                self._reject("crc" if "CRC" in e.message else "decode")
                i += 1
                continue
            except Exception:  # noqa: BLE001 - pymavlink may raise others on garbage; never let them out
                self._reject("decode")
                i += 1
                continue
            out.append(m)
            self.frames += 1
            self.bytes_in_frames += total
            i += total
        del buf[:i]
        return out

    def stats(self) -> dict:
        return {
            "bytes_in": self.bytes_in,
            "bytes_in_frames": self.bytes_in_frames,
            "bytes_discarded": self.bytes_discarded,
            "bytes_pending": self.bytes_pending,
            "frames": self.frames,
            "bad_frames": dict(self.bad),
        }


class Inbox:
    """The messages of the types one subscriber asked for, oldest first; thread-safe. When full, the oldest
    is dropped (counted in ``overflowed``): a state estimate wants the newest."""

    def __init__(self, types: Iterable[str], maxlen: int = 4096):
        self.types = frozenset(types)
        self._q: deque = deque()
        self._lock = threading.Lock()
        self.maxlen = maxlen
        self.overflowed = 0
        self.delivered = 0

    def put(self, msg: Any) -> None:
        with self._lock:
            if len(self._q) >= self.maxlen:
                self._q.popleft()
                self.overflowed += 1
            self._q.append(msg)
            self.delivered += 1

    def drain(self) -> list:
        """Every message waiting, oldest first (and empty the inbox)."""
        with self._lock:
            out = list(self._q)
            self._q.clear()
        return out


class MavlinkLink:
    """One MAVLink connection: a reader (thread or :meth:`poll`) feeding :class:`Inbox` es, and a writer.

    ``connection``: see :func:`open_transport`. ``threaded``: read in a daemon thread (hardware: the loop
    never waits on the serial port); else the systems call :meth:`poll` in their updates (SIL: what was
    written before the update is read in it). ``system_id``: accept only messages from this MAVLink system
    (None: any). ``source_system`` / ``source_component``: the header of what :meth:`send` writes (the FMU's
    side of a SIL uses 1/1, PX4's autopilot ids). ``tx_limit``: bytes the transmit buffer may hold.
    """

    READ_CHUNK = 4096
    MAX_READ_PER_POLL = 1 << 16  # bytes one poll reads at most, so one update's cost stays bounded

    def __init__(
        self,
        connection: str | int | Transport | Any,
        *,
        baud: int | None = 921600,
        threaded: bool = True,
        system_id: int | None = None,
        source_system: int = 255,
        source_component: int = 191,  # MAV_COMP_ID_ONBOARD_COMPUTER
        tx_limit: int = 1 << 16,
        poll_interval: float = 0.01,
        dialect: Any = mavlink2,
    ):
        self.transport = open_transport(connection, baud)
        self.dialect = dialect
        self.framer = MavlinkFramer(dialect)
        self.system_id = system_id
        self._mav = dialect.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self._inboxes: dict[str, list[Inbox]] = {}
        self._lock = threading.Lock()  # the framer, the counters and the dispatch
        self._tx_lock = threading.Lock()
        self._tx = bytearray()
        self.tx_limit = tx_limit
        self.poll_interval = poll_interval
        self.unused: dict[str, int] = {}
        self.other_system = 0
        self.read_errors = RejectCounter()
        self.write_errors = RejectCounter()
        self.sent = 0
        self.bytes_sent = 0  # bytes the transport took (frames and raw)
        self.tx_dropped = 0
        self.closed = False  # the stream ended (EOF / EIO): nothing more will be read
        self._closing = False
        self._stop = threading.Event()
        self.threaded = threaded
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(target=self._reader, name="mavlink-reader", daemon=True)
            self._thread.start()

    # ------------------------------------------------------------------ reading

    def subscribe(self, types: Iterable[str], maxlen: int = 4096) -> Inbox:
        """An :class:`Inbox` that receives every accepted message whose ``get_type()`` is in ``types``."""
        inbox = Inbox(types, maxlen)
        with self._lock:
            for t in inbox.types:
                self._inboxes.setdefault(t, []).append(inbox)
        return inbox

    def _dispatch(self, msgs: list) -> None:
        for m in msgs:
            if self.system_id is not None and m.get_srcSystem() != self.system_id:
                self.other_system += 1
                continue
            name = m.get_type()
            boxes = self._inboxes.get(name)
            if not boxes:
                self.unused[name] = self.unused.get(name, 0) + 1
                continue
            for box in boxes:
                box.put(m)

    def ingest(self, data: bytes | bytearray) -> None:
        """Frame and dispatch ``data`` as if it had been read (the reader and :meth:`poll` call this)."""
        with self._lock:
            self._dispatch(self.framer.feed(data))

    def _read_available(self) -> int:
        """Read (non-blocking) and ingest what is waiting, up to :attr:`MAX_READ_PER_POLL`; errors counted.
        Returns the bytes read, or -1 after a read error."""
        if self.closed or self._closing:
            return 0
        total = 0
        while total < self.MAX_READ_PER_POLL:
            try:
                data = self.transport.read(self.READ_CHUNK)
            except LinkClosedError as e:
                self.read_errors.record(e)
                self.closed = True
                return -1
            except Exception as e:  # noqa: BLE001 - a reader never dies of a read error; it counts it
                self.read_errors.record(e)
                return -1
            if not data:
                break
            total += len(data)
            self.ingest(data)
        return total

    def poll(self) -> int:
        """Read what is waiting now, without blocking; returns the bytes read. A no-op with a reader thread."""
        return 0 if self.threaded else max(self._read_available(), 0)

    def _reader(self) -> None:
        while not self._stop.is_set() and not self.closed:
            fd = self.transport.fileno()
            if fd is not None:
                try:
                    ready, _, _ = select.select([fd], [], [], self.poll_interval)
                except (OSError, ValueError) as e:  # the fd was closed under us
                    self.read_errors.record(e)
                    self.closed = True
                    break
                if not ready:
                    continue
            got = self._read_available()
            if got < 0 or (got == 0 and fd is None):
                self._stop.wait(self.poll_interval)  # an error, or a transport without a descriptor: no spin

    @property
    def reader_alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # ------------------------------------------------------------------ writing

    @property
    def mav(self) -> Any:
        """This link's pymavlink ``MAVLink`` instance: its ``*_encode`` methods build messages for :meth:`send`."""
        return self._mav

    def send(self, msg: Any) -> bool:
        """Pack ``msg`` (MAVLink v2, this link's header and sequence) and write it without blocking. False if
        the transmit buffer was full (the frame is dropped whole and counted in ``tx_dropped``)."""
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        with self._tx_lock:
            if self._closing:
                return False
            self._flush_locked()
            if len(self._tx) + len(buf) > self.tx_limit:
                self.tx_dropped += 1
                return False
            self._tx += buf
            self.sent += 1
            self._flush_locked()
        return True

    def write_raw(self, data: bytes | bytearray) -> None:
        """Queue raw bytes (tests: corrupted frames, junk) behind what is already queued."""
        with self._tx_lock:
            self._tx += data
            self._flush_locked()

    def flush(self, timeout: float = 0.0) -> bool:
        """Write what is queued; wait up to ``timeout`` s (wall clock) for room. True if nothing is left."""
        deadline = time.monotonic() + timeout
        while True:
            with self._tx_lock:
                self._flush_locked()
                if not self._tx:
                    return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.0005)

    def _flush_locked(self) -> None:
        while self._tx:
            try:
                n = self.transport.write(self._tx)
            except Exception as e:  # noqa: BLE001 - a writer never raises into the loop; it counts
                self.write_errors.record(e)
                self._tx.clear()  # the link is broken: what was queued cannot be delivered
                return
            if n <= 0:
                return
            del self._tx[:n]
            self.bytes_sent += n

    @property
    def tx_pending(self) -> int:
        return len(self._tx)

    # ------------------------------------------------------------------ lifecycle

    def stats(self) -> dict:
        with self._lock:
            boxes = {id(b): b for bs in self._inboxes.values() for b in bs}.values()
            out = self.framer.stats()
            out.update(
                unused=dict(self.unused),
                other_system=self.other_system,
                inbox_overflow=sum(b.overflowed for b in boxes),
                read_errors=dict(self.read_errors.by_reason),
                write_errors=dict(self.write_errors.by_reason),
                sent=self.sent,
                bytes_sent=self.bytes_sent,
                tx_dropped=self.tx_dropped,
                tx_pending=len(self._tx),
                closed=self.closed,
                reader_alive=self.reader_alive,
            )
        return out

    def close(self) -> None:
        """Stop the reader thread, then close the transport (if this link opened it); safe to call twice."""
        if self._closing:
            return
        self._closing = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        with self._tx_lock:
            self.transport.close()

    def __enter__(self) -> MavlinkLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
