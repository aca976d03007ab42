"""Exceptions raised on bad user input.

Every message is one line that names the file (or source), the field and what was
expected, so the CLI can print it without a traceback.
"""

from __future__ import annotations


class OrrError(Exception):
    """Base class for errors the command line reports as one clean line."""


class ScenarioError(OrrError):
    """A scenario name, file or field is invalid.

    Args:
        source: the scenario file path or built-in name.
        field: dotted path of the offending field (empty for file-level problems).
        message: what was expected and what was found.
    """

    def __init__(self, source: str, field: str, message: str) -> None:
        self.source = source
        self.field = field
        self.message = message
        shown = field if len(field) <= 80 else field[:77] + "..."  # a YAML key can be any length
        where = f"{source}: field '{shown}'" if field else f"{source}"
        super().__init__(f"{where}: {message}")


class LayoutError(OrrError):
    """The generator could not make a layout with a collision-free start-to-goal route."""


class Stopped(OrrError):
    """A long run was stopped by a signal after saving what it had finished.

    ``exit_status`` is the shell's convention, 128 + the signal number (130 for SIGINT,
    143 for SIGTERM), which the command line exits with instead of 2.
    """

    def __init__(self, message: str, signum: int) -> None:
        super().__init__(message)
        self.exit_status = 128 + int(signum)
