"""Pieces every ``vgswarm`` command shares: one-line errors, ``--out`` paths, help texts.

Every command's output path behaves the same (:func:`out_parser`, :func:`check_out_dir`,
:func:`check_out_file`, :func:`created_folders`): an empty path is refused, a folder where a
file is expected (and the reverse) is named, missing parent folders are created, and folders a
failed command created are removed again if they are still empty.
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import NoReturn

import typer

from vgswarm.errors import ConfigError


def fail(message: str, code: int = 2) -> NoReturn:
    """Print ``error: message`` on stderr and exit with ``code``."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def out_parser(option: str = "--out") -> Callable[[str], Path]:
    """A typer ``parser`` for a path option that refuses an empty value (which ``Path`` would
    silently read as the current folder)."""

    def parse(text: str) -> Path:
        if not text.strip():
            fail(f"{option} must not be empty; give a path (e.g. {option} runs/mine)")
        return Path(text)

    return parse


def _writable_ancestor(path: Path, option: str) -> None:
    """Refuse ``path`` when its nearest existing ancestor is a file or does not accept files
    (probed with a temporary file, which also catches read-only and special file systems)."""
    ancestor = path
    while not ancestor.exists() and ancestor.parent != ancestor:
        ancestor = ancestor.parent
    if ancestor.exists() and not ancestor.is_dir():
        raise ConfigError(
            f"{option} {str(path)!r} cannot be created: {str(ancestor)!r} is a file, not a folder"
        )
    try:
        tempfile.NamedTemporaryFile(dir=ancestor, prefix=".probe-", delete=True).close()
    except OSError as err:
        raise ConfigError(
            f"output directory {str(path)!r} cannot be written: {err.strerror or err}"
        ) from None


def check_out_dir(path: Path, option: str = "--out") -> Path:
    """Check, creating nothing, that folder ``path`` can be made or written (ConfigError)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ConfigError(
            f"{option} {str(path)!r} cannot be written: it is a file, not a folder (outputs are "
            "written into it)"
        )
    _writable_ancestor(path, option)
    return path


def check_out_file(path: Path, option: str = "--out") -> Path:
    """Check, creating nothing, that file ``path`` can be written (its folder made)."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{option} {str(path)!r} is a folder; give a file name")
    _writable_ancestor(path.parent, option)
    return path


def _missing(path: Path) -> list[Path]:
    """``path`` and its ancestors that do not exist yet, deepest first."""
    missing = []
    path = Path(path).absolute()
    while not path.exists() and path.parent != path:
        missing.append(path)
        path = path.parent
    return missing


class Folders:
    """The folders a command creates (:func:`created_folders`)."""

    def __init__(self) -> None:
        self.created: list[Path] = []

    def track(self, path: Path | None) -> Path | None:
        """Note ``path`` and its ancestors that do not exist yet (made later, by a writer)."""
        if path is not None:
            self.created += _missing(Path(path))
        return path

    def make(self, path: Path) -> Path:
        """Create folder ``path`` (and its parents) now and check that it accepts files."""
        from vgswarm.atomic import ensure_writable_dir

        self.track(path)
        return ensure_writable_dir(Path(path))

    def remove_empty(self) -> None:
        for folder in sorted(set(self.created), key=lambda p: len(p.parts), reverse=True):
            with contextlib.suppress(OSError):  # not empty, or already gone
                folder.rmdir()


@contextlib.contextmanager
def created_folders(*paths: Path | None) -> Iterator[Folders]:
    """Folders made within the block (``paths``, and those given to the yielded
    :class:`Folders`) are removed again, if still empty, when the block fails: an error, a
    missing extra, a non-zero exit. An interruption (Ctrl-C) keeps them."""
    folders = Folders()
    for path in paths:
        folders.track(path)
    try:
        yield folders
    except BaseException as err:
        # an interruption, or the exit that reports one, keeps them; so does a clean exit
        interrupted = isinstance(err, KeyboardInterrupt) or isinstance(
            err.__context__, KeyboardInterrupt
        )
        if not interrupted and not (isinstance(err, typer.Exit) and err.exit_code == 0):
            folders.remove_empty()
        raise


def names_help(what: str, names: list[str], default: str | None) -> str:
    """Help text listing the choices of an option and its default."""
    text = f"{what}: {', '.join(names)}."
    return text if default is None else f"{text} Default: {default}."


def _hide_flag_types() -> None:
    """Show boolean flags as flags in ``--help`` (typer prints ``<bool>`` after them, as if
    they took a value)."""
    from typer.core import TyperOption

    shown = getattr(TyperOption, "display_type_rich", None)
    if shown is None or getattr(shown, "_vgswarm", False):
        return

    def display_type_rich(self, ctx):  # type: ignore[no-untyped-def]
        return None if getattr(self, "is_flag", False) else shown(self, ctx)

    display_type_rich._vgswarm = True  # type: ignore[attr-defined]
    TyperOption.display_type_rich = display_type_rich  # type: ignore[method-assign]


_hide_flag_types()
