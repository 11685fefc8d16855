"""Bounded least-recently-used caches of the built solvers and Functions of one process.

A built solver holds its Ipopt application, MUMPS' factor storage and its Functions' work
vectors; measured ~40 MB of resident memory per solver on random 8-waypoint missions, where
every plan builds 2-3 new structures (the free passage times' windows depend on the
mission) and the SX Functions of their non-sample rows (~8 MB each). Unbounded, a process
planning 8 such missions in a row grew from 190 to 554 MB and kept growing (a sweep, a
notebook, the test suite); bounded, the evicted solvers are freed.
"""

from __future__ import annotations

__all__ = ["LRUCache"]


class LRUCache(dict):
    """A ``dict`` that keeps at most ``size`` entries, evicting the least recently used.

    ``hit(key)`` returns the value (now the most recently used) or None; ``put(key, value)``
    evicts the oldest entries first. Plain ``dict`` access (``in``, ``clear``, ``len``)
    works as usual and does not count as a use.
    """

    def __init__(self, size: int):
        super().__init__()
        self.size = int(size)

    def hit(self, key):
        """The cached value of ``key`` (marked most recently used), or None."""
        if key not in self:
            return None
        value = self.pop(key)
        self[key] = value
        return value

    def put(self, key, value):
        """Store ``value`` under ``key``, evicting the least recently used beyond ``size``."""
        self.pop(key, None)
        while self and len(self) >= self.size:
            del self[next(iter(self))]
        self[key] = value
        return value
