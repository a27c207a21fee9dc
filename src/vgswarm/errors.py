"""Exceptions with messages meant for users: say what was wrong and how to fix it."""


class VgswarmError(Exception):
    """Base class; the CLI prints these as one line and exits non-zero."""


class ScenarioError(VgswarmError, ValueError):
    """A scenario name, file or override is invalid."""


class ConfigError(VgswarmError, ValueError):
    """A controller, perception or run setting is invalid."""


def first_validation_error(err: Exception) -> str:
    """One line for a pydantic ``ValidationError``: the first field and its message, and how
    many more there are (pydantic's own text runs over many lines and links to its docs)."""
    errors = err.errors()  # type: ignore[attr-defined]
    if not errors:
        return str(err)
    first = errors[0]
    loc = ".".join(str(p) for p in first["loc"]) or "value"
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{loc}: {first['msg'].removeprefix('Value error, ')}{more}"
