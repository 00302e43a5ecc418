"""BLAS thread bounding: every BLAS numpy loaded runs the policy's thread count, and the log says so."""

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from trackd.inference import threads


def _blas_threads() -> set[int]:
    return {pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"}


def test_the_loaded_blas_runs_the_requested_thread_count():
    np.ones((4, 4)) @ np.ones((4, 4))  # numpy's own OpenBLAS is loaded and in use
    with threadpool_limits(limits=None):  # restore what the process had afterwards
        how = threads.limit_blas_threads(1)
        assert _blas_threads() == {1}
        assert how.startswith("threadpoolctl: ") and "=1" in how

