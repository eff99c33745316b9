"""One math thread per worker process: parallelism is processes, not BLAS threads.

The pipeline is single-job, CPU-bound Python + numpy/scipy, and a machine runs one worker
process per core. OpenBLAS (numpy's and scipy's bundled copies) otherwise starts one thread
per core *in every process*: the small matrix products of the reconstruction then spread
over threads that spin-wait for work, so N workers on N cores oversubscribe the cores and
burn CPU doing nothing. Measured on the 2-core VM (synthetic 5 s / 20 kHz X2/X31 passages,
``analyse_passage`` alone): 260-287 ms CPU per passage with the default threads, 119-123 ms
with one thread, at load average 6.5-6.8 (``time.process_time``; interleaved runs).

An operator who wants threads anyway sets ``OPENBLAS_NUM_THREADS`` (or ``OMP_NUM_THREADS``)
explicitly: :func:`single_threaded_math` only fills in variables that are not set.
"""

from __future__ import annotations

import ctypes
import os

_ENV_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
# Entry points of the OpenBLAS builds numpy and scipy wheels bundle (64-bit interface has
# the ``64_`` suffix), plus the plain name of a system OpenBLAS.
_SETTERS = (
    "scipy_openblas_set_num_threads64_",
    "scipy_openblas_set_num_threads",
    "openblas_set_num_threads64_",
    "openblas_set_num_threads",
)


def _loaded_openblas() -> list[str]:
    """Paths of the OpenBLAS libraries already mapped into this process (Linux)."""
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as f:
            paths = {line.split()[-1] for line in f if "openblas" in line.lower()}
    except OSError:
        return []
    return sorted(p for p in paths if p.startswith("/"))


def single_threaded_math() -> int:
    """Limit BLAS / OpenMP to ``OPENBLAS_NUM_THREADS`` (default 1) threads in this process.

    Sets the environment (inherited by processes started later, read by a library when it
    loads) and, for OpenBLAS libraries already loaded, calls their ``set_num_threads``.

    Returns
    -------
    int
        Number of loaded OpenBLAS libraries that were reconfigured.
    """
    for name in _ENV_VARS:
        os.environ.setdefault(name, "1")
    try:
        n_threads = max(1, int(os.environ["OPENBLAS_NUM_THREADS"]))
    except ValueError:
        n_threads = 1
    done = 0
    for path in _loaded_openblas():
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for symbol in _SETTERS:
            fn = getattr(lib, symbol, None)
            if fn is not None:
                fn.argtypes = [ctypes.c_int]
                fn.restype = None
                fn(n_threads)
                done += 1
                break
    return done
