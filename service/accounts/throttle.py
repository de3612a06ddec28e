"""Sign-in throttling: too many failed attempts for one e-mail or one client in a window -> wait.

A sliding window of failure times per key (the normalised e-mail, and the client address), kept
in the process. With several app processes each keeps its own counts, so the effective limit is
per process; a shared store (Redis) can replace ``LoginThrottle`` behind the same three methods.
A successful sign-in clears the e-mail's failures.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Iterable

__all__ = ["LoginThrottle"]


class LoginThrottle:
    """At most ``max_failures`` failures per key within ``window_s`` seconds."""

    def __init__(
        self,
        max_failures: int = 10,
        window_s: float = 15 * 60,
        *,
        clock: Callable[[], float] = time.monotonic,
        max_keys: int = 100_000,
    ) -> None:
        if max_failures < 1 or window_s <= 0:
            raise ValueError(
                f"need max_failures >= 1 and window_s > 0, got {max_failures} and {window_s}"
            )
        self.max_failures = max_failures
        self.window_s = window_s
        self._clock = clock
        self._max_keys = max_keys
        self._failures: dict[str, deque[float]] = {}
        self._lock = threading.Lock()

    def _recent(self, key: str, now: float) -> deque[float]:
        times = self._failures.get(key)
        if times is None:
            return deque()
        while times and times[0] <= now - self.window_s:
            times.popleft()
        if not times:
            del self._failures[key]
        return times

    def retry_after(self, keys: Iterable[str]) -> float:
        """Seconds until any of ``keys`` may try again; 0 when none is blocked."""
        with self._lock:
            now = self._clock()
            wait = 0.0
            for key in keys:
                times = self._recent(key, now)
                if len(times) >= self.max_failures:
                    wait = max(wait, times[-self.max_failures] + self.window_s - now)
            return wait

    def failed(self, keys: Iterable[str]) -> None:
        with self._lock:
            now = self._clock()
            if len(self._failures) >= self._max_keys:
                # Bounded memory under a spray of made-up e-mails: forget everything expired,
                # and if that is not enough, the oldest keys.
                for key in list(self._failures):
                    self._recent(key, now)
                while len(self._failures) >= self._max_keys:
                    self._failures.pop(next(iter(self._failures)))
            for key in keys:
                self._failures.setdefault(key, deque()).append(now)

    def succeeded(self, key: str) -> None:
        with self._lock:
            self._failures.pop(key, None)
