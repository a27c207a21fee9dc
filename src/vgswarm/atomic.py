"""Writing results so that an interruption leaves complete files or none."""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import shutil
import signal
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from vgswarm.errors import ConfigError


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C (:func:`sigterm_as_interrupt`): every clean-up that Ctrl-C
    runs also runs for it; commands exit with 143 (128 + SIGTERM) instead of 130."""


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises :class:`Terminated` (main thread only; elsewhere a
    no-op): a scheduler's or ``kill``'s stop ends a command as Ctrl-C does, not abruptly."""
    try:
        previous = signal.signal(signal.SIGTERM, _raise_terminated)
    except (ValueError, AttributeError):  # not the main thread, or no SIGTERM on this OS
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def interrupt_exit_code(err: BaseException) -> int:
    """The shell's exit code for an interruption: 143 for SIGTERM, 130 for Ctrl-C."""
    return 143 if isinstance(err, Terminated) else 130


@contextlib.contextmanager
def deferred_interrupts() -> Iterator[None]:
    """Hold Ctrl-C and SIGTERM until the block ends (only in the main thread; elsewhere a
    no-op); then Ctrl-C raises KeyboardInterrupt and SIGTERM goes to the handler it would
    have reached."""
    received: list[int] = []
    held = [signal.SIGINT] + ([signal.SIGTERM] if hasattr(signal, "SIGTERM") else [])
    try:
        previous = {
            s: signal.signal(s, lambda signum, frame: received.append(signum)) for s in held
        }
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if signal.SIGINT in received:
            raise KeyboardInterrupt
        if received:  # SIGTERM: its own handler (Terminated), or the default (the end)
            handler = previous[signal.SIGTERM]
            if callable(handler):
                handler(signal.SIGTERM, None)
            elif handler == signal.SIG_DFL:
                signal.raise_signal(signal.SIGTERM)


def ensure_writable_dir(path: Path) -> Path:
    """Create ``path`` if needed and check it accepts files; clear error otherwise."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=path, prefix=".probe-", delete=True)
        probe.close()
    except OSError as err:
        raise ConfigError(
            f"output directory {str(path)!r} cannot be written: {err.strerror}"
        ) from None
    return path


def write_files_atomically(
    out_dir: Path, writers: dict[str, Callable[[Path], None]], remove: Iterable[str] = ()
) -> None:
    """Write every file into a staging folder, then move them all into ``out_dir`` at once.

    Each writer gets the staging path of its file. Ctrl-C while staging leaves ``out_dir``
    untouched; the final moves run with Ctrl-C deferred, so the set lands whole. The files of
    ``out_dir`` named in ``remove`` (outdated by the new set) are deleted in the same step.
    """
    out_dir = ensure_writable_dir(out_dir)
    staging = Path(tempfile.mkdtemp(prefix=".staging-", dir=out_dir))
    try:
        for name, write in writers.items():
            write(staging / name)
        with deferred_interrupts():
            for name in writers:
                os.replace(staging / name, out_dir / name)
            for name in remove:
                if name not in writers:
                    with contextlib.suppress(FileNotFoundError):
                        (out_dir / name).unlink()
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _create_temporary(path: Path) -> tuple[int, Path]:
    """A new hidden file beside ``path``, open for writing, and its name.

    Created with mode 0o666 less the umask, like any file ``open(path, "w")`` makes (``mkstemp``
    would give 0o600, and the rename would keep it).
    """
    for _ in range(100):
        tmp = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name beside {str(path)!r}")


def write_json_atomic(path: Path, data: Any) -> None:
    """Write one JSON file atomically (temporary file, then rename); mode as for ``open``."""
    path = Path(path)
    fd, tmp = _create_temporary(path)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=2, sort_keys=False)
            fh.write("\n")
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
