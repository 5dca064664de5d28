"""One BLAS thread while a fit runs.

The fit's linear algebra is many small and medium products (7x7 solves,
n x 20 normal equations, a bootstrap chunk's weighted cycle sums). OpenBLAS
threads such products and its threads then spin waiting for the next one:
on a two-core machine that doubled the CPU time of ``identify fit`` and,
with the fit's own worker processes on the cores, oversubscribed them
(measured: 7.6 s against 14 s of CPU for one fit). The fit's parallelism is
its worker processes, so BLAS is held to one thread meanwhile.

Where the BLAS is not OpenBLAS (MKL, Accelerate) or the loaded libraries
cannot be listed (no /proc), this does nothing.
"""

from __future__ import annotations

import contextlib
import ctypes
from collections.abc import Callable, Iterator

#: Thread-count setters of the OpenBLAS builds numpy and scipy ship (the
#: wheels' prefixed and 64-bit-integer names) and of a system OpenBLAS.
_SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
            "openblas_set_num_threads64_", "openblas_set_num_threads")


def _loaded_openblas() -> list[tuple[Callable, Callable]]:
    """(set, get) of the thread count of every OpenBLAS in this process."""
    try:
        with open("/proc/self/maps", encoding="utf-8") as fh:
            paths = {line.split()[-1] for line in fh if "/" in line}
    except OSError:
        return []
    out = []
    for path in sorted(p for p in paths if "openblas" in p.rsplit("/", 1)[-1].lower()):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _SETTERS:
            get = name.replace("_set_", "_get_")
            if hasattr(lib, name) and hasattr(lib, get):
                out.append((getattr(lib, name), getattr(lib, get)))
                break
    return out


@contextlib.contextmanager
def single_threaded_blas() -> Iterator[None]:
    """BLAS on one thread inside the block (worker processes forked inside
    inherit it); the previous thread counts are restored after."""
    libs = _loaded_openblas()
    before = [int(get()) for _, get in libs]
    for set_, _ in libs:
        set_(1)
    try:
        yield
    finally:
        for (set_, _), n in zip(libs, before):
            set_(n)
