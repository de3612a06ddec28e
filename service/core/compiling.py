"""Compiling the numba kernels, with numba's on-disk cache where it is safe to keep one."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["njit_kernel"]

# The package's own modules; a kernel defined anywhere else is a copy loaded under another name.
_PACKAGE_PREFIX = "service."


def njit_kernel(function: Callable[..., Any], **options: Any) -> Any:
    """``numba.njit(**options)(function)``, cached on disk (next to its module, or in the user's
    cache) when that is safe, so that later processes load the kernel instead of compiling it.

    A cache entry records the module that wrote it, and a process that loads the entry imports
    that module by name. A kernel module loaded under another name than its package's (a script
    that imports the file by path, say) would leave entries that every later process fails to
    load, and the kernels, /classify with them, would fail until the files were deleted. Such a
    copy compiles in every process instead, as does a module with no writable cache location.
    """
    import numba

    if function.__module__.startswith(_PACKAGE_PREFIX):
        try:
            return numba.njit(cache=True, **options)(function)
        except RuntimeError:  # no writable cache location
            pass
    return numba.njit(**options)(function)
