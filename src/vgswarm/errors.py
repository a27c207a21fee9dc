"""Exceptions with messages meant for users: say what was wrong and how to fix it."""


class VgswarmError(Exception):
    """Base class; the CLI prints these as one line and exits non-zero."""


class ScenarioError(VgswarmError, ValueError):
    """A scenario name, file or override is invalid."""


class ConfigError(VgswarmError, ValueError):
    """A controller, perception or run setting is invalid."""
