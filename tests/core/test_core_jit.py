"""semslam_core.jit: the kernels' compile options, and the in-memory fallback where no cache is writable."""

from __future__ import annotations

import numba
import numpy as np

from semslam_core import jit


def test_kernels_are_nogil_and_fall_back_to_no_cache(monkeypatch):
    real = numba.njit
    calls = []

    def njit(*args, cache=False, **opts):
        calls.append(cache)
        if cache:
            raise RuntimeError("cannot cache function: no locator available")  # what numba raises read-only
        return real(*args, cache=cache, **opts)

    monkeypatch.setattr(jit.numba, "njit", njit)

    @jit.kernel("float64(float64[::1])", fastmath=True)
    def total(x):  # pragma: no cover (compiled)
        s = 0.0
        for v in x:
            s += v
        return s

    assert calls == [True, False]
    assert total(np.arange(5.0)) == 10.0
    assert total.targetoptions["nogil"] is True and total.targetoptions["fastmath"]
