"""
The one compiler of the per-sample kernels: numba, cached on disk, with a Python fallback.

Every scalar kernel of the package (:mod:`.kernels`, ``control.kernels``, ``sim.kernels``)
is decorated with :func:`jit`, i.e. ``numba.njit(cache=True, error_model='numpy')``
without fastmath, so the compiled code rounds like the Python source it is compiled from;
the one exception is the continuous simulator's trajectory kernel (``simulate`` in mode
continuous, Monte-Carlo), which may fuse multiply-adds (``contract``: the same operations,
rounded once instead of twice).

* **Fallback.** ``NUMBA_DISABLE_JIT=1`` (numba's own switch) makes every kernel plain
  Python on floats and tuples: the same source, the same results to round-off.  The
  kernels avoid what differs between the two (a float division by zero raises in Python,
  ``math.sin(inf)`` raises in Python): they guard those cases explicitly.
* **Disk cache.** numba writes the compiled code next to the source (``__pycache__``) and,
  where that folder is read-only (a colcon install), in a per-user cache folder
  (numba's user-wide locator; ``NUMBA_CACHE_DIR`` overrides both).  A clean clone
  compiles from scratch: the cache is never needed for correctness.
* **Stale caches.** numba invalidates a cached function only when *its own* file changes,
  not when a kernel it calls in another file does (numba's documented limitation).
  :func:`purge_stale_caches` therefore stamps the in-tree caches with a hash of all
  kernel sources and removes them when any of those sources changed; it runs at import.
"""

import hashlib
import os
from pathlib import Path
import time
from typing import Callable

import numba

#: The kernel modules, relative to the package root; a change to any of them recompiles all.
KERNEL_SOURCES = ('lie/jit.py', 'lie/kernels.py', 'lie/se2_kernels.py', 'control/kernels.py',
                  'control/theorem1_kernels.py', 'sim/kernels.py', 'sim/se2_kernels.py')
_PACKAGE = Path(__file__).resolve().parent.parent
_STAMP = 'lie_regulator_kernels.stamp'

#: False when NUMBA_DISABLE_JIT=1: the kernels then run as plain Python.
ENABLED = not numba.config.DISABLE_JIT


def jit(fn: Callable = None, *, parallel: bool = False, inline: bool = False,
        nogil: bool = False, refcount: bool = True, contract: bool = False) -> Callable:
    """
    Compile `fn` with numba (cached; parallel=True for prange loops; FMA only if contract).

    inline=True inlines the function into its compiled callers at numba's IR level
    (``inline='always'``): no call, and no reference counting of the arrays passed, in the
    innermost loops.  nogil=True releases the GIL during the call: for the whole-trajectory
    kernels (other Python threads run meanwhile); the per-sample ones keep it (releasing and
    taking it back would be a tenth of a regulator step).  refcount=False compiles without
    numba's runtime (``_nrt=False``): the arrays passed from Python are borrowed, not
    wrapped in a reference-counted record each (an allocation per argument) and counted
    by atomic operations at every use; for a kernel that allocates no array, called
    from Python on every sample.  contract=True lets LLVM fuse a multiply and an add into
    one FMA instruction (fastmath's 'contract' flag only: no reassociation, NaN and inf
    kept), rounding once where the source rounds twice; for the continuous trajectory
    kernel, whose results then differ from the interpreted source's in the last bits.
    """
    def wrap(f: Callable) -> Callable:
        return numba.njit(cache=True, nogil=nogil, error_model='numpy', parallel=parallel,
                          inline='always' if inline else 'never', _nrt=refcount,
                          fastmath={'contract'} if contract else False)(f)
    return wrap if fn is None else wrap(fn)


#: numba.prange: a parallel loop in a parallel kernel, range() with the JIT disabled.
prange = numba.prange


def lock(kernel: Callable) -> None:
    """
    Stop `kernel` compiling for new argument types (its compiled ones keep running).

    numba's dispatcher then checks a call's argument types in C against the overloads it
    has and raises TypeError for others at once, instead of compiling for them on a hot
    path: a caller can pass its inputs unchecked and convert them only on that error.  A
    no-op with the JIT disabled (plain Python functions).
    """
    disable = getattr(kernel, 'disable_compile', None)
    if disable is not None and kernel.overloads:
        disable()


def sources_digest() -> str:
    """Return a hash of every kernel source file (the key of the in-tree cache)."""
    h = hashlib.sha256()
    for rel in KERNEL_SOURCES:
        path = _PACKAGE / rel
        h.update(rel.encode())
        h.update(path.read_bytes() if path.exists() else b'')
    return h.hexdigest()[:16]


def purge_stale_caches() -> bool:
    """
    Remove the in-tree numba caches of the kernel modules if any kernel source changed.

    Returns True when caches were removed.  Quietly does nothing where the folders are
    read-only (an installed package, whose sources do not change under its caches).
    """
    digest = sources_digest()
    folders = sorted({(_PACKAGE / rel).parent / '__pycache__' for rel in KERNEL_SOURCES})
    stamp = folders[0] / _STAMP
    try:
        if stamp.read_text() == digest:
            return False
    except OSError:
        pass
    removed = False
    try:
        for folder in folders:
            if not folder.is_dir():
                continue
            for rel in KERNEL_SOURCES:
                stem = Path(rel).stem
                if (_PACKAGE / rel).parent / '__pycache__' != folder:
                    continue
                for cached in folder.glob(f'{stem}.*.nb[ic]'):
                    cached.unlink(missing_ok=True)
                    removed = True
        stamp.parent.mkdir(exist_ok=True)
        tmp = stamp.with_suffix(f'.{os.getpid()}.tmp')
        tmp.write_text(digest)
        tmp.replace(stamp)
    except OSError:
        pass
    return removed


def timed(warm_up: Callable[[], object]) -> float:
    """Run `warm_up` (which compiles or loads kernels) and return its wall time in s."""
    start = time.perf_counter()
    warm_up()
    return time.perf_counter() - start


purge_stale_caches()
