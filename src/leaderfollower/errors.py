"""Errors the user can cause, and the exit codes the command line maps them to."""

from __future__ import annotations

EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_NUMERICAL_FAILURE = 3


def one_line(text: str) -> str:
    """``text`` with line breaks and other control characters shown as escapes, so that a message
    quoting user text (a robot name with a newline in it) stays on one line."""
    return "".join(ch if ch.isprintable() or ch == " " else repr(ch)[1:-1] for ch in text)


class InputError(Exception):
    """Bad input: an unreadable file, a schema violation or a value out of range (exit code 2)."""


class ScenarioError(InputError):
    """A scenario field that does not hold what was expected.

    ``field`` is a dotted path such as ``robots[2].gains.kx``; ``source`` names the file it came
    from, when there is one. ``str(error)`` is the one-line message the command line prints.
    """

    def __init__(self, field: str, message: str, source: str | None = None) -> None:
        self.field = field
        self.message = message
        self.source = source
        super().__init__(str(self))

    def __str__(self) -> str:
        where = f"{self.source}: " if self.source else ""
        what = f"{self.field}: " if self.field else ""
        return one_line(f"{where}{what}{self.message}")

    def within(self, prefix: str) -> ScenarioError:
        """The same error with ``prefix`` put before the field path (``robots[2]`` + ``gains.kx``)."""
        field = f"{prefix}.{self.field}" if self.field else prefix
        return ScenarioError(field, self.message, self.source)

    def in_file(self, source: str) -> ScenarioError:
        """The same error naming the file it came from."""
        return ScenarioError(self.field, self.message, source)


class MissingDependency(InputError):
    """An optional dependency a command needs is not installed; the message says what to install
    (exit code 2, like any input the user can fix)."""


class NumericalFailure(Exception):
    """The integration failed (step size underflow) or diverged; exit code 3."""
