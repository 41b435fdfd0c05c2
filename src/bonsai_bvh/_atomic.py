"""Writing a file all at once: a temporary file in the target's folder, then a rename.

Used by ``BVH.save`` and the image writers. An interrupted write never leaves a truncated file
or a temporary one behind, errors name the target (never the temporary name), and the file gets
the permissions of any new file (``0o666`` less the umask), or keeps those of the file it replaces.
"""

from __future__ import annotations

import errno
import os
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

__all__ = ["write_atomic"]


def _umask() -> int:
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)  # elsewhere: read it by setting it (and put it back at once)
    os.umask(mask)
    return mask


def write_atomic(path: str | os.PathLike[str], write: Callable[[BinaryIO], None]) -> Path:
    """Write ``path`` through ``write(file)``, atomically.

    The parent folder is created when missing. The data is flushed to disk before the rename.

    Parameters
    ----------
    path : str or os.PathLike
        The file to (re)place.
    write : callable
        ``write(fh)`` writes the content to the binary file object ``fh``.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OSError
        Of the same kind as the failure (``PermissionError``, ``NotADirectoryError`` ...), with
        ``filename`` set to `path`.
    """
    path = Path(path)
    parent = path.parent
    tmp = None
    try:
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except FileExistsError:  # a part of the folder path is a file
            raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(path)) from None
        try:
            mode = stat.S_IMODE(os.stat(path).st_mode)
        except FileNotFoundError:
            mode = 0o666 & ~_umask()
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent)
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
        tmp = None
    except OSError as exc:
        raise _naming(exc, path) from None
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
    return path


def _naming(exc: OSError, path: Path) -> OSError:
    """The same kind of error, naming ``path`` instead of whatever file the call failed on."""
    if exc.errno is None:  # e.g. an encoder's OSError("cannot write mode RGBA as JPEG")
        return OSError(f"cannot write {path}: {exc}")
    try:
        return type(exc)(exc.errno, exc.strerror, str(path))
    except Exception:  # noqa: BLE001 - a subclass with another constructor
        return OSError(exc.errno, exc.strerror, str(path))
