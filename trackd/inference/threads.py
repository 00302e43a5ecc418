"""Bounding BLAS threads where policy inference runs.

A policy tick is a few small matrix products; letting BLAS spread them over every core costs
more in wake-ups than it saves and steals the cores the sensor tasks run on. OpenMP builds keep
the count per calling thread, so the policy sets it from the thread that runs inference (the
daemon's executor thread), on its first tick there. Order of preference:

1. ``threadpoolctl`` when installed (knows every BLAS/OpenMP flavour);
2. OpenBLAS's own ``*_set_num_threads`` found among the loaded libraries (numpy's wheels ship
   OpenBLAS under a prefixed name);
3. the ``OPENBLAS_NUM_THREADS``/``OMP_NUM_THREADS``/``MKL_NUM_THREADS`` environment variables,
   which only reach libraries loaded afterwards.
"""

from __future__ import annotations

import ctypes
import os
from typing import Any

_ENV_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
_SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads", "openblas_set_num_threads64_", "openblas_set_num_threads")
_keep: list[Any] = []  # threadpoolctl limits object must stay alive


def _loaded_blas_libraries() -> list[str]:
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as maps:
            paths = {line.split()[-1] for line in maps if line.strip()}
    except OSError:
        return []
    return sorted(p for p in paths if "blas" in os.path.basename(p).lower() and ".so" in os.path.basename(p))


def limit_blas_threads(threads: int) -> str:
    """Limit BLAS to ``threads`` threads; returns how it was done (for the log)."""
    try:
        from threadpoolctl import threadpool_limits  # type: ignore[import-not-found]
    except ImportError:
        pass
    else:
        _keep.append(threadpool_limits(limits=threads))
        return "threadpoolctl"
    done = []
    for path in _loaded_blas_libraries():
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _SETTERS:
            setter = getattr(lib, name, None)
            if setter is not None:
                setter.argtypes = [ctypes.c_int]
                setter(int(threads))
                done.append(name)
                break
    for var in _ENV_VARS:
        os.environ[var] = str(threads)
    return ",".join(done) if done else "environment"
