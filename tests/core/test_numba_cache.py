"""numba's disk cache survives a kernel module loaded under another name.

A cache entry records the module that wrote it, and a process loading the entry imports that
module by name. A copy of a kernel module loaded under a foreign name (a script importing the
file by path) used to leave entries that every later process failed to load: /classify
answered 500 until the files were deleted. ``service.core.compiling.njit_kernel`` caches only
under the package's own names.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import service.modeling.joint_scanner as joint_scanner

# Four frames of 16 joints, all at one point: a body the compiled scanner reads.
FRAMES = "[" + ",".join(["[" + ",".join(["[0.5,1,-2]"] * 16) + "]"] * 4) + "]"
SCAN = f"assert scanner.scan_joints({FRAMES!r}.encode(), 0) is not None"


def run_python(code: str, cache: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        env=env, capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip


def test_a_copy_under_another_name_leaves_the_cache_loadable(tmp_path: Path) -> None:
    cache = tmp_path / "numba-cache"
    copied = run_python(
        f"""
        import importlib.util, sys
        spec = importlib.util.spec_from_file_location("copied_scanner", {joint_scanner.__file__!r})
        scanner = importlib.util.module_from_spec(spec)
        sys.modules["copied_scanner"] = scanner
        spec.loader.exec_module(scanner)
        {SCAN}
        """,
        cache,
    )
    assert copied.returncode == 0, copied.stderr
    # A later process under the package's own name compiles or loads the kernel and runs it.
    for _ in range(2):  # the second one loads what the first one cached
        real = run_python(f"import service.modeling.joint_scanner as scanner\n{SCAN}", cache)
        assert real.returncode == 0, real.stderr
    assert any(cache.rglob("*.nbi")), "the package's own process should have cached the kernel"
