"""A small bounded least-recently-used cache owned by the object that needs it.

Module-level caches in slung are instances of :class:`BoundedCache` (never bare dicts), so
each has an owner, a bound and a ``clear()``.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Any, Callable, Hashable

from .errors import InvalidInputError

__all__ = ["BoundedCache"]


class BoundedCache:
    """LRU cache of at most ``maxsize`` entries (``0`` disables it).

    >>> c = BoundedCache(2); c.get("a", lambda: 1); c.get("b", lambda: 2); c.get("c", lambda: 3)
    1
    2
    3
    >>> len(c), "a" in c
    (2, False)
    """

    def __init__(self, maxsize: int):
        if isinstance(maxsize, bool) or not isinstance(maxsize, int) or maxsize < 0:
            raise InvalidInputError(f"maxsize must be an integer >= 0, got {maxsize!r}")
        self.maxsize = maxsize
        self._entries: OrderedDict = OrderedDict()

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, key: Hashable) -> bool:
        return key in self._entries

    def get(self, key: Hashable, build: Callable[[], Any]) -> Any:
        """The value for ``key``, built with ``build()`` on a miss (and kept, LRU-bounded)."""
        if key in self._entries:
            self._entries.move_to_end(key)
            return self._entries[key]
        value = build()
        if self.maxsize > 0:
            self._entries[key] = value
            while len(self._entries) > self.maxsize:
                self._entries.popitem(last=False)
        return value

    def clear(self) -> None:
        """Drop every entry."""
        self._entries.clear()
