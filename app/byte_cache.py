"""A least-recently-used cache bounded by bytes, not by entries.

Why bytes: what the series path keeps differs by four orders of magnitude (a 2 000-point plot
is ~100 kB of JSON, a 200 000-point one or a forty-minute recording's decompressed member tens
of MB), so a cap on the number of entries bounds nothing — 128 entries of a review link
holder's distinct zoom windows once held gigabytes. Thread-safe; an entry larger than the
whole budget is not kept at all.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Hashable
from dataclasses import dataclass
from typing import Generic, TypeVar

__all__ = ["ByteLRU", "CacheStats"]

V = TypeVar("V")


@dataclass(frozen=True)
class CacheStats:
    budget_bytes: int
    bytes: int
    entries: int
    hits: int
    misses: int
    evictions: int


class ByteLRU(Generic[V]):
    """``get``/``put`` with each value's size in bytes; the least recently used entries go
    first once the sizes add up to more than ``budget_bytes``."""

    def __init__(self, budget_bytes: int) -> None:
        if budget_bytes < 0:
            raise ValueError(f"budget_bytes must be ≥ 0, got {budget_bytes}")
        self.budget_bytes = int(budget_bytes)
        self._lock = threading.Lock()
        self._entries: OrderedDict[Hashable, tuple[V, int]] = OrderedDict()
        self._bytes = 0
        self._hits = self._misses = self._evictions = 0

    def get(self, key: Hashable) -> V | None:
        with self._lock:
            found = self._entries.get(key)
            if found is None:
                self._misses += 1
                return None
            self._entries.move_to_end(key)
            self._hits += 1
            return found[0]

    def put(self, key: Hashable, value: V, nbytes: int) -> None:
        """Keep ``value`` (``nbytes`` large), evicting the least recently used as needed."""
        nbytes = max(0, int(nbytes))
        with self._lock:
            old = self._entries.pop(key, None)
            if old is not None:
                self._bytes -= old[1]
            if nbytes > self.budget_bytes:
                return
            self._entries[key] = (value, nbytes)
            self._bytes += nbytes
            while self._bytes > self.budget_bytes:
                _, (_, size) = self._entries.popitem(last=False)
                self._bytes -= size
                self._evictions += 1

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()
            self._bytes = 0

    def stats(self) -> CacheStats:
        with self._lock:
            return CacheStats(self.budget_bytes, self._bytes, len(self._entries), self._hits,
                              self._misses, self._evictions)
