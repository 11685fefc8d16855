"""Atomic file writes: a temporary file in the target's directory, renamed when complete.

A failed or interrupted write leaves any earlier file untouched and no partial output.
"""

from __future__ import annotations

import os
import tempfile

from dynamics.errors import InvalidInputError

__all__ = ["replace_atomically", "atomic_target", "write_atomically", "set_normal_mode"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def set_normal_mode(tmp: str) -> None:
    """Give the temporary file ``tmp`` the permissions of a normally created file (0666 minus
    the umask): ``tempfile.mkstemp`` creates files readable by the owner only."""
    os.chmod(tmp, 0o666 & ~_umask())


def replace_atomically(tmp: str, path: str) -> None:
    """Rename the finished temporary file ``tmp`` onto ``path``, with the permissions of a
    normally created file (:func:`set_normal_mode`)."""
    set_normal_mode(tmp)
    os.replace(tmp, path)


def atomic_target(path: str) -> tuple[str, str]:
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d):
        raise InvalidInputError(f"output directory does not exist: {d}")
    suffix = os.path.splitext(path)[1].lower()
    fd, tmp = tempfile.mkstemp(prefix=".slung-", suffix=suffix, dir=d)
    os.close(fd)
    return path, tmp


def write_atomically(path, write) -> str:
    """Call ``write(tmp_path)`` on a temporary file next to ``path``, then rename it to ``path``.

    On any failure (including ``KeyboardInterrupt``) the temporary file is removed and an
    earlier ``path`` is left untouched. ``write`` may replace the (empty) temporary file.
    Returns ``path``.
    """
    path, tmp = atomic_target(path)
    try:
        write(tmp)
        replace_atomically(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path
