"""Swarmlink link state: rolling-counter checks per sender (:class:`CounterTracker`) and the count of
rejected frames by reason (:class:`RejectCounter`), for the bridge and the node emulator."""

from __future__ import annotations

from collections.abc import Hashable

from .errors import OutOfRangeError

__all__ = ["CounterTracker", "RejectCounter"]


class CounterTracker:
    """Rolling-counter check per key (e.g. (node, MsgType)) for a counter modulo ``modulus``.

    :meth:`accept` is True for the first frame of a key and for a counter ahead of the last accepted
    one, ``0 < (c - last) mod m <= m/2`` (so it survives wrap and up to m/2 - 1 lost frames); a repeated
    counter counts in :attr:`repeated`, an older one in :attr:`stale`, and both give False. Call
    :meth:`reset` when a node restarts (HEARTBEAT uptime went backwards).
    """

    def __init__(self, modulus: int):
        if isinstance(modulus, bool) or not isinstance(modulus, int) or modulus < 2:
            raise ValueError(f"modulus = {modulus!r}: must be an integer >= 2")
        self.modulus = modulus
        self._half = modulus // 2
        self._last: dict[Hashable, int] = {}
        self.accepted = 0
        self.repeated = 0
        self.stale = 0

    def accept(self, key: Hashable, counter: int) -> bool:
        """True if ``counter`` is new for ``key`` (and remember it); False if repeated or stale."""
        if not 0 <= counter < self.modulus:
            raise OutOfRangeError(f"counter = {counter!r} is outside [0, {self.modulus - 1}]")
        last = self._last.get(key)
        if last is not None:
            d = (counter - last) % self.modulus
            if d == 0:
                self.repeated += 1
                return False
            if d > self._half:
                self.stale += 1
                return False
        self._last[key] = counter
        self.accepted += 1
        return True

    def last(self, key: Hashable) -> int | None:
        """The last accepted counter of ``key`` (None before the first)."""
        return self._last.get(key)

    def reset(self, key: Hashable | None = None) -> None:
        """Forget ``key`` (all keys if None): its next frame is accepted whatever its counter."""
        if key is None:
            self._last.clear()
        else:
            self._last.pop(key, None)


class RejectCounter:
    """Counts rejected frames by reason: the exception's class name (``"BadLengthError"``, ...).

    Meant for :class:`ProtocolError` subclasses; any exception is accepted, so a receive loop can
    count an unexpected one (e.g. ``CanOperationError``) the same way instead of dying.
    """

    def __init__(self) -> None:
        self.by_reason: dict[str, int] = {}
        self.last_error: BaseException | None = None

    def add(self, error: BaseException) -> None:
        """Count ``error`` under its class name."""
        name = type(error).__name__
        self.by_reason[name] = self.by_reason.get(name, 0) + 1
        self.last_error = error

    record = add

    @property
    def total(self) -> int:
        return sum(self.by_reason.values())

    def __repr__(self) -> str:
        return f"RejectCounter(total={self.total}, by_reason={dict(sorted(self.by_reason.items()))})"
