"""Bounding BLAS threads where policy inference runs.

A policy tick is a few small matrix products; letting BLAS spread them over every core costs
more in wake-ups than it saves and steals the cores the sensor tasks run on. OpenMP builds keep
the count per calling thread, so the policy sets it from the thread that runs inference (the
daemon's executor thread), on its first tick there. threadpoolctl knows every BLAS and OpenMP
flavour numpy may have loaded.
"""

from __future__ import annotations

from threadpoolctl import threadpool_info, threadpool_limits


def limit_blas_threads(threads: int) -> str:
    """Limit BLAS (and OpenMP) to ``threads`` threads; returns what was limited, for the log."""
    threadpool_limits(limits=threads)
    limited = sorted({f"{pool['internal_api']}={pool['num_threads']}" for pool in threadpool_info()})
    # Said, not hidden: with no BLAS loaded yet there was nothing to bound.
    return "threadpoolctl: " + (", ".join(limited) if limited else "no BLAS or OpenMP library loaded")
