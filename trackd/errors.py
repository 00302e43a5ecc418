"""Errors a user can act on. Each renders as one line; the CLI prints it and exits."""

from __future__ import annotations

from collections.abc import Iterable


class TrackdError(Exception):
    """Base of every error meant for the user rather than for a traceback.

    ``exit_code`` follows the CLI convention: 1 refused or failed, 2 bad usage or bad input.
    """

    exit_code = 1


class UsageError(TrackdError):
    exit_code = 2


class InputError(TrackdError):
    """Bad input from a file (config, model, log, course): exit status 2."""

    exit_code = 2


class UnknownNameError(TrackdError, KeyError):
    """A name chosen in config or on the command line that no plugin registered."""

    exit_code = 2

    def __init__(self, kind: str, name: str, known: Iterable[str]) -> None:
        self.kind = kind
        self.name = name
        self.known = sorted(known)
        listed = ", ".join(self.known) if self.known else "none registered"
        super().__init__(f"unknown {kind} {name!r}; known: {listed}")

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0])


class ConfigError(InputError):
    """One problem at one place of a config file."""

    def __init__(self, file: str, key: str, message: str) -> None:
        self.file = file
        self.key = key
        self.message = message
        where = f"{file}: {key}" if key else file
        super().__init__(f"{where}: {message}")


class ConfigErrors(InputError):
    """Every problem found in one config file, one line each."""

    def __init__(self, errors: list[ConfigError]) -> None:
        self.errors = errors
        super().__init__("\n".join(str(e) for e in errors))
