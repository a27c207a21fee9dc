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


@contextlib.contextmanager
def deferred_interrupts() -> Iterator[None]:
    """Hold Ctrl-C until the block ends (only in the main thread; elsewhere a no-op)."""
    received: list[Any] = []
    try:
        previous = signal.signal(signal.SIGINT, lambda *args: received.append(args))
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if received:
            raise KeyboardInterrupt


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
