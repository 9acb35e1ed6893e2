"""Compiled kernels: numba's ``njit`` with the project's settings.

Kernels are compiled on their first call and cached on disk (next to the module, or in numba's per-user cache
when the installation is read-only), so a process after the first loads them in milliseconds. They take and
return numpy arrays only. ``NUMBA_DISABLE_JIT=1`` runs them as plain Python (slow; for debugging).

Only modules on the labeling path import this one: numba takes ~0.3 s to import, which ``caal --help`` and
``caal calibrate`` do not pay.
"""

from __future__ import annotations

import warnings

import numba

#: every kernel made by :func:`kernel` (numba dispatchers; ``.signatures`` lists those loaded in this process)
KERNELS: list = []
_WARNED: list = []


def kernel(function):
    """``function`` compiled in nopython mode, cached, releasing the GIL (threads may run kernels at once).

    Where numba finds no folder to cache in (a read-only installation and home), the kernel is compiled in every
    process instead, with one warning that says how to give it one."""
    try:
        dispatcher = numba.njit(cache=True, nogil=True)(function)
    except RuntimeError as exc:  # numba: "cannot cache function ...: no locator available"
        if not _WARNED:
            _WARNED.append(exc)
            warnings.warn(f"caal's compiled kernels cannot be cached ({exc}); each run compiles them (~5 s): "
                          "set NUMBA_CACHE_DIR to a writable folder", RuntimeWarning, stacklevel=2)
        dispatcher = numba.njit(cache=False, nogil=True)(function)
    KERNELS.append(dispatcher)
    return dispatcher
