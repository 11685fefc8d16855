"""Reading a user's text file: one-line errors naming the path and what the file should be."""

from __future__ import annotations

__all__ = ["open_binary", "read_utf8"]


def open_binary(path: str, what: str, error: type[Exception]):
    """``open(path, "rb")``; raises ``error`` (one line starting with the path) when the file
    is missing, a directory or unreadable; ``what`` names the file in the message."""
    try:
        return open(path, "rb")
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise error(f"{path}: is a directory, not a {what}") from None
    except OSError as exc:
        raise error(f"{path}: cannot read {what}: {exc.strerror}") from None


def read_utf8(path: str, what: str, error: type[Exception]) -> str:
    """The UTF-8 text of ``path`` (a leading BOM dropped).

    Raises ``error`` (one line starting with the path) when the file is missing, a directory,
    unreadable or not UTF-8; ``what`` names the file in the message (e.g. ``"mission file"``).
    """
    with open_binary(path, what, error) as fh:
        try:
            raw = fh.read()
        except OSError as exc:
            raise error(f"{path}: cannot read {what}: {exc.strerror}") from None
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: {what} is not UTF-8 text (byte {exc.start})") from None
