"""The station's freed memory handed back to the system every few seconds (glibc's ``malloc_trim``).

The station churns large short-lived buffers: camera frames (0.9 MB each, ~60 a
second, ~2 s of them kept for every attempt's window; two copies each on the way
in), the kNN window's distance blocks, a model's arrays at each experiment's
load. glibc's malloc maps a request over its mmap threshold on its own, but the
first such buffer freed *raises* the threshold to its size (up to 32 MiB): from
then on these buffers are carved out of the malloc arenas, where smaller
allocations made in between pin the space, and glibc gives an arena's memory back
only from its top. So the arenas keep a high-water mark of free fragments, resident:
in a 10-minute soak 50-183 MB of the station's 259-399 MB of arenas were free.

Fixing the threshold instead (``mallopt(M_MMAP_THRESHOLD)``) maps every such
buffer afresh, page faults included: the kNN window decision went from 3.2 to
6.5-8.0 ms of CPU (bench/bench_predict.py). ``malloc_trim(0)`` releases the free
pages inside every arena (0.4-1.2 ms a call, here), and the buffers keep their fast
reuse in between. ``singulate station`` and ``demo`` start the trimming thread.
"""

from __future__ import annotations

import ctypes
import functools
import platform
import threading
import time

TRIM_EVERY_S = 10.0


@functools.cache
def _libc():
    """glibc, its functions' types set once (this runs every few seconds); None off glibc."""
    if platform.libc_ver()[0] != "glibc":
        return None
    try:
        libc = ctypes.CDLL(None)
    except OSError:
        return None
    if hasattr(libc, "malloc_trim"):
        libc.malloc_trim.argtypes = (ctypes.c_size_t,)
    if hasattr(libc, "mallinfo2"):
        libc.mallinfo2.restype = _MallInfo2
    return libc


def return_free_memory() -> bool:
    """Give the free pages inside glibc's arenas back to the system now; False off glibc."""
    libc = _libc()
    if libc is None or not hasattr(libc, "malloc_trim"):
        return False
    libc.malloc_trim(0)
    return True


def start_returning_free_memory(every_s: float = TRIM_EVERY_S) -> threading.Thread | None:
    """A daemon thread calling ``return_free_memory()`` every ``every_s``; None off glibc."""
    if not return_free_memory():
        return None

    def run() -> None:
        while True:
            time.sleep(every_s)
            return_free_memory()
    thread = threading.Thread(target=run, name="malloc-trim", daemon=True)
    thread.start()
    return thread


class _MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                                      "fsmblks", "uordblks", "fordblks", "keepcost")]


def malloc_figures() -> dict | None:
    """glibc's ``mallinfo2()`` over every arena, in bytes: taken from the system in the arenas
    (``arena``) and as mappings of their own (``mmap``), handed out (``in_use``), free inside the
    arenas (``free``); None where malloc is not glibc's (or older than glibc 2.33)."""
    libc = _libc()
    if libc is None or not hasattr(libc, "mallinfo2"):
        return None
    m = libc.mallinfo2()
    return {"arena": m.arena, "mmap": m.hblkhd, "in_use": m.uordblks, "free": m.fordblks}
