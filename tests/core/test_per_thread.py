"""PerThreadCache: one object per thread and key, bounded per thread."""

from __future__ import annotations

import threading

from service.core.per_thread import PerThreadCache


def test_a_key_gives_the_same_object_in_a_thread_and_another_in_another_thread() -> None:
    made: list[int] = []

    def make(key: int) -> list[int]:
        made.append(key)
        return [key]

    cache: PerThreadCache[int, list[int]] = PerThreadCache(make)
    first = cache.get(3)
    assert cache.get(3) is first and made == [3]
    elsewhere: list[list[int]] = []
    thread = threading.Thread(target=lambda: elsewhere.append(cache.get(3)))
    thread.start()
    thread.join()
    assert elsewhere[0] == [3] and elsewhere[0] is not first and made == [3, 3]


def test_a_thread_keeps_at_most_max_entries_keys() -> None:
    cache: PerThreadCache[int, object] = PerThreadCache(lambda key: object(), max_entries=2)
    one = cache.get(1)
    cache.get(2)
    assert cache.get(1) is one  # two keys fit
    cache.get(3)  # a third starts over
    assert cache.get(1) is not one
