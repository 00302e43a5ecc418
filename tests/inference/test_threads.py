"""BLAS thread bounding: the loaded OpenBLAS is told directly; otherwise the environment."""

import os

from trackd.inference import threads


def test_loaded_openblas_is_limited_directly():
    import numpy  # noqa: F401  (loads numpy's OpenBLAS)

    how = threads.limit_blas_threads(1)
    assert how == "threadpoolctl" or "set_num_threads" in how


def test_without_a_known_library_the_environment_is_set(monkeypatch):
    monkeypatch.setattr(threads, "_loaded_blas_libraries", lambda: [])
    for var in threads._ENV_VARS:
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setitem(__import__("sys").modules, "threadpoolctl", None)  # as if not installed
    assert threads.limit_blas_threads(3) == "environment"
    assert all(os.environ[v] == "3" for v in threads._ENV_VARS)
