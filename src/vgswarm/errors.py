"""Exceptions with messages meant for users: say what was wrong and how to fix it."""


class VgswarmError(Exception):
    """Base class; the CLI prints these as one line and exits non-zero."""


class ScenarioError(VgswarmError, ValueError):
    """A scenario name, file or override is invalid."""


class ConfigError(VgswarmError, ValueError):
    """A controller, perception or run setting is invalid."""


def first_validation_error(err: Exception, whole: str = "value") -> str:
    """One line for a pydantic ``ValidationError``: the first field and its message, and how
    many more there are (pydantic's own text runs over many lines and links to its docs).
    ``whole`` names the model itself, for errors of a check across its fields."""
    errors = err.errors()  # type: ignore[attr-defined]
    if not errors:
        return str(err)
    first = errors[0]
    loc = ".".join(str(p) for p in first["loc"]) or whole
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{loc}: {first['msg'].removeprefix('Value error, ')}{more}"


def first_line(err: BaseException) -> str:
    """The first line of an exception's message (its type's name if it has none): libraries'
    messages can run over many lines, and the CLI prints one."""
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__
