"""One BLAS thread while a run executes, so that its numbers do not depend on where it ran.

OpenBLAS may split a matrix product differently for different thread counts, which changes the
last bits of a DQN policy's Q-values and can reorder near-ties. Worker processes get
``OPENBLAS_NUM_THREADS=1`` in their environment; a run executed in this process (``--jobs 1``)
asks every OpenBLAS already loaded to use one thread for the duration, as threadpoolctl would.
Where no OpenBLAS can be found (another BLAS, another platform) this does nothing.
"""

from __future__ import annotations

import ctypes
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

_NAMES = (
    ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
    ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"),
    ("openblas_set_num_threads64_", "openblas_get_num_threads64_"),
    ("openblas_set_num_threads", "openblas_get_num_threads"),
)


def _loaded_openblas() -> list[tuple[Any, Any]]:
    """``(set, get)`` thread-count functions of each OpenBLAS mapped into this process."""
    try:
        maps = Path("/proc/self/maps").read_text(encoding="utf-8", errors="replace")
    except OSError:
        return []
    paths = sorted(
        {
            line.split()[-1]
            for line in maps.splitlines()
            if "openblas" in line.lower() and line.split()[-1].startswith("/")
        }
    )
    found = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for set_name, get_name in _NAMES:
            if hasattr(lib, set_name) and hasattr(lib, get_name):
                setter, getter = getattr(lib, set_name), getattr(lib, get_name)
                getter.restype = ctypes.c_int
                setter.argtypes = [ctypes.c_int]
                found.append((setter, getter))
                break
    return found


@contextmanager
def single_blas_thread() -> Iterator[None]:
    libs = _loaded_openblas()
    before = [int(get()) for _, get in libs]
    for set_, _ in libs:
        set_(1)
    try:
        yield
    finally:
        for (set_, _), n in zip(libs, before, strict=True):
            set_(n)
