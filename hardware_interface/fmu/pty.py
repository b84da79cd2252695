"""A pseudo-terminal standing in for the FMU's USB serial port (tests and SIL): :func:`open_pty` and
:func:`open_fmu_pty_link`.

The pty's *master* end is the FMU's side (what an :class:`~.encoder.FmuEncoder` or a fake FMU writes into); its
*slave* end is the onboard computer's serial device: ``device`` (``/dev/pts/N``) is opened by path exactly as
``/dev/ttyACM0`` would be on hardware. The slave is put in raw mode (a tty's default line discipline echoes,
maps CR to NL and waits for a newline: it would corrupt every binary frame).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from .connection import MavlinkLink, set_raw

__all__ = ["PtyPair", "open_pty", "FmuPtyLink", "open_fmu_pty_link"]


@dataclass
class PtyPair:
    """Both ends of a pty (file descriptors) and the slave's path; :meth:`close` is safe to call twice."""

    master_fd: int
    slave_fd: int
    device: str
    _closed: bool = field(default=False, repr=False)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        fds, self.master_fd, self.slave_fd = (self.master_fd, self.slave_fd), -1, -1
        for fd in fds:
            if fd < 0:
                continue  # its user closed it and said so (set it to -1): the number may be reused by now
            try:
                os.close(fd)
            except OSError:
                pass  # already closed: nothing left to release

    def close_master(self) -> None:
        """Close the FMU's end only (a USB cable pulled): the host's reads then end with EIO / end of file."""
        fd, self.master_fd = self.master_fd, -1
        if fd >= 0:
            os.close(fd)

    def __enter__(self) -> PtyPair:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_pty() -> PtyPair:
    """A new pty: raw slave, non-blocking master."""
    master, slave = os.openpty()
    try:
        set_raw(slave)
        os.set_blocking(master, False)
        device = os.ttyname(slave)
    except BaseException:
        os.close(master)
        os.close(slave)
        raise
    return PtyPair(master, slave, device)


@dataclass
class FmuPtyLink:
    """The SIL's serial link: ``fmu`` (a :class:`MavlinkLink` on the master, MAVLink ids 1/1 as PX4's
    autopilot; give it to an ``FmuEncoder`` or write a fake FMU's frames into it) and ``host`` (a
    :class:`MavlinkLink` that opened ``device`` by path, as the onboard computer opens the FMU's port; give it to
    ``FmuStateSource`` and ``PilotReferenceSource``). :meth:`close` stops the host's reader, closes both links
    and the pty; safe to call twice."""

    fmu: MavlinkLink
    host: MavlinkLink
    pty: PtyPair
    _closed: bool = field(default=False, repr=False)

    @property
    def device(self) -> str:
        return self.pty.device

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.host.close()
        self.fmu.close()
        self.pty.close()

    def __enter__(self) -> FmuPtyLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_fmu_pty_link(*, threaded: bool = False, tx_limit: int = 1 << 16, system_id: int | None = None) -> FmuPtyLink:
    """A pty with an FMU-side link on the master and a host link on the slave's path. ``threaded``: give the
    host a reader thread (hardware-like) instead of reading in the systems' updates (``poll``, the default:
    what the encoder wrote before an update is read in it, so a SIL stays close to deterministic)."""
    pty = open_pty()
    try:
        fmu = MavlinkLink(pty.master_fd, threaded=False, source_system=1, source_component=1, tx_limit=tx_limit)
        host = MavlinkLink(pty.device, baud=None, threaded=threaded, system_id=system_id)
    except BaseException:
        pty.close()
        raise
    return FmuPtyLink(fmu, host, pty)
