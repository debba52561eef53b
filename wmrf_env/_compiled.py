"""The switch and decorator of the compiled (numba) kernels, for every floor that has some.

``ENABLED`` is True when numba imports and ``WMRF_KERNELS`` is not ``0`` in the environment
(read at import); callers read it at call time, so tests can switch it off to run the numpy
reference paths. :func:`jit` compiles with ``cache=True`` (the first-ever call compiles and
writes the cache next to the module; later processes load it) or returns the function
unchanged without numba.
"""

from __future__ import annotations

import os

try:  # numba is a core dependency; the numpy paths remain for platforms without it
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    HAVE_NUMBA = False

#: whether the compiled kernels are used (numba importable and not WMRF_KERNELS=0)
ENABLED = HAVE_NUMBA and os.environ.get("WMRF_KERNELS", "1") != "0"


def jit(fn):
    """``numba.njit(cache=True, nogil=True)`` of ``fn``, or ``fn`` itself without numba."""
    if not HAVE_NUMBA:
        return fn
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)


def jit_inline(fn):
    """:func:`jit` inlined into its compiled callers (numba's ``inline="always"``).

    For helpers that take many arguments or return tuples, which LLVM would otherwise keep
    as calls inside the kernels' inner loops.
    """
    if not HAVE_NUMBA:
        return fn
    return numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")(fn)
