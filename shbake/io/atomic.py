"""Atomic output: write to a temporary name in the target folder, then rename.

A crash, a kill or Ctrl-C while writing leaves at most a hidden temporary
file (``.name.XXXX.tmp``), never a truncated output under the real name, and
an existing output is only replaced once the new one is complete and on disk
(the temporary file is fsync'ed, then ``os.replace``, atomic on POSIX within
one file system, then the folder is fsync'ed).  On an error or Ctrl-C
(``KeyboardInterrupt``; the CLI turns SIGTERM into an exit that unwinds the
same way) the temporary file is removed; only SIGKILL or a power cut can
leave one behind, and never under the real name.

Every writer in shbake goes through :func:`atomic_path` (images, previews,
irradiance maps) or :func:`write_text_atomic` (coeffs.json, reports).
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator

from shbake.errors import OutputError

__all__ = ["atomic_path", "write_text_atomic", "TEMP_SUFFIX"]

#: Every temporary file is named ``.<name>.<random><TEMP_SUFFIX><ext>``.
TEMP_SUFFIX = ".tmp"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _check_target(path: str) -> str:
    if not path:
        raise OutputError("no output file name given")
    folder = os.path.dirname(os.path.abspath(path)) or "."
    if not os.path.isdir(folder):
        raise OutputError(f"{path}: the folder {folder} does not exist")
    if os.path.isdir(path):
        raise OutputError(f"{path}: is a folder, not a file name")
    if not os.access(folder, os.W_OK):
        raise OutputError(f"{path}: the folder {folder} is not writable")
    return folder


def _fsync(path: str, directory: bool = False) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY | (os.O_DIRECTORY if directory else 0))
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str) -> Iterator[str]:
    """Yield a temporary path beside ``path``; rename it to ``path`` on success.

    The temporary name keeps the extension of ``path`` (image writers choose
    the format by it).  On any exception (and on ``KeyboardInterrupt`` or
    ``SystemExit``) the temporary file is removed and ``path`` is left as it
    was.  An ``OSError`` while creating, writing or renaming becomes an
    :class:`OutputError` naming ``path``.
    """
    folder = _check_target(path)
    base = os.path.basename(path)
    _, ext = os.path.splitext(base)
    # the name is chosen first and the file created inside the try, so an
    # interruption at any moment leaves no temporary file behind (the name
    # holds 48 random bits, so it is nobody else's file)
    # os.urandom, not secrets: the same 48 random bits without secrets' ~6 ms import
    tmp = os.path.join(folder, f".{base}.{os.urandom(6).hex()}{TEMP_SUFFIX}{ext}")
    made = False
    try:
        os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
        made = True
        yield tmp
        _fsync(tmp)
        os.chmod(tmp, 0o666 & ~_umask())  # created 0600; give the usual permissions
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)  # also when the interruption came right after creating it
        if isinstance(e, OSError) and not isinstance(e, OutputError):
            where = f"cannot write in {folder}" if not made else "cannot write"
            raise OutputError(f"{path}: {where} ({e.strerror or e})") from None
        raise
    _fsync(folder, directory=True)


def write_text_atomic(path: str, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically; ``"-"`` writes to stdout."""
    if path == "-":
        try:
            sys.stdout.write(text)
            sys.stdout.flush()
        except BrokenPipeError:
            raise
        except OSError as e:
            raise OutputError(f"stdout: cannot write ({e.strerror or e})") from None
        return
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
