"""The project's exception hierarchy.

``AvaError`` is the root. ``AvaInputError`` (also a ``ValueError``) means the user gave
something invalid — the message names the field, the value and what to do; the CLI
prints it on one line and exits with code 2. ``SimulationDiverged`` means a closed-loop
run left its safe envelope; it carries the :class:`~diagrams.run.ExitStatus`; the CLI exits with code 3.
"""

from __future__ import annotations


class AvaError(Exception):
    """Root of every error this project raises on purpose."""


class AvaInputError(AvaError, ValueError):
    """Invalid user input (assembly, scenario, command-line option)."""


class AssemblyError(AvaInputError):
    """An assembly description is invalid; the message names the field and the fix."""


class SimulationDiverged(AvaError):
    """A run stopped early because the state left its envelope; ``.status`` says why."""

    def __init__(self, status: object, message: str, time: float):
        super().__init__(message)
        self.status = status
        self.time = time
