"""What the in-process A/B benchmarks share (``features_ab.py``, ``scanner_ab.py``): loading
another checkout's copy of a module, and timing two modules alternately on the same machine."""

from __future__ import annotations

import importlib.util
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import numpy as np


def load_compared(checkout: Path, relative: Path, name: str) -> ModuleType:
    """The other checkout's file ``relative``, loaded as the module ``name`` (its imports
    resolve in this checkout's package)."""
    spec = importlib.util.spec_from_file_location(name, checkout / relative)
    if spec is None or spec.loader is None:
        raise SystemExit(f"--compare-with {checkout}: cannot load {relative} from it")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # numba resolves a kernel's globals through it
    spec.loader.exec_module(module)
    return module


def alternated_medians(
    modules: dict[str, ModuleType],
    call: Callable[[ModuleType], object],
    *,
    rounds: int,
    calls: int,
    between: Callable[[], object] | None = None,
) -> dict[str, list[float]]:
    """Per module, each round's median microseconds of ``call(module)``, the modules taking
    turns round by round; ``between()``, if given, runs before every timed call, untimed."""
    medians: dict[str, list[float]] = {name: [] for name in modules}
    for _ in range(rounds):
        for name, module in modules.items():
            call(module)
            times = np.empty(calls)
            for i in range(calls):
                if between is not None:
                    between()
                began = time.perf_counter_ns()
                call(module)
                times[i] = time.perf_counter_ns() - began
            medians[name].append(float(np.median(times)) / 1000.0)
    return medians
