"""How the project's numba kernels are compiled: ``nogil`` (two robots' frames run on two cores), no bounds checks,
cached on disk (beside the module, else in the user's cache folder: the first call after an install compiles, later
processes load it in ~0.1 s), and compiled in memory where no cache location is writable (a read-only install
without a home) instead of failing at import."""

from __future__ import annotations

import numba


def kernel(signature=None, **options):
    """``numba.njit`` with the project's options; ``signature`` (one or a list): compiled now, else on first call;
    ``options`` add to or override ``nogil=True, boundscheck=False`` (e.g. ``fastmath``, ``error_model``)."""
    args = (signature,) if signature else ()
    opts = {"nogil": True, "boundscheck": False, **options}

    def wrap(fn):
        try:
            return numba.njit(*args, cache=True, **opts)(fn)
        except RuntimeError:  # no writable cache location: compile in memory
            return numba.njit(*args, cache=False, **opts)(fn)

    return wrap
