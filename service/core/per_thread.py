"""Objects made once per thread and key, then reused: working arrays a caller overwrites.

A request's arrays have the shapes of the previous request's, and already allocated, warm arrays
spare both the allocations and the cache misses of fresh ones. Per thread, because a caller
writes into them; bounded per thread, because a stream of different shapes would otherwise grow
without end.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

__all__ = ["PerThreadCache"]

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


class PerThreadCache(Generic[K, V]):
    """``get(key)`` is ``make(key)`` the first time in a thread, the same object afterwards.

    A thread keeps at most ``max_entries`` keys; at the limit it starts over.
    """

    def __init__(self, make: Callable[[K], V], *, max_entries: int = 8) -> None:
        self._make = make
        self._max_entries = max_entries
        self._local = threading.local()

    def get(self, key: K) -> V:
        entries: dict[K, V] | None = getattr(self._local, "entries", None)
        if entries is None:
            entries = self._local.entries = {}
        found = entries.get(key)
        if found is None:
            if len(entries) >= self._max_entries:
                entries.clear()
            found = entries[key] = self._make(key)
        return found
