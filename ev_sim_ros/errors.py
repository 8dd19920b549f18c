"""Errors that carry a one-line message telling the user what to fix."""


class EvSimError(Exception):
    """Base class: bad input or environment; the CLI prints the message alone and exits 2."""


class ConfigError(EvSimError, ValueError):
    """A vehicle, scenario or parameter file is invalid (names the key)."""


class CycleError(EvSimError, ValueError):
    """A driving-cycle file is invalid (names the file and line)."""


class UserError(EvSimError):
    """Any other bad input given on the command line."""
