"""XLA:CPU compile options for jitted calls made of many small kernels (the fusion step's 49 x 49 cells).

Recent XLA:CPU hands reductions and small products to YNNPACK fusions; on a 2,401-cell step each is a library call
that costs more than its arithmetic. Measured on a 2-core VM (one fusion step, one packet, 3,000 calls, two runs
each): p50 0.23-0.31 ms with them off against 0.48-0.50 ms on. The estimator (``estimate_batch``,
``estimate_one``) uses them too: a batch with readings below the floor adds a (B, G, N) Tobit term, an elementwise
loop that the YNNPACK fusions make slow. A mission's 8-snapshot batch (antennas that listened and did not decode)
took p50 0.19 ms with them off against 1.1-1.5 ms on (one process, 2,000 calls each); the benchmark's 8,192
packets without a floor run alike (best of runs, JAX's default dispatch: 112-113k snapshots/s off, 112-124k
on; one XLA worker: 84-87k off, 68-76k on). Measured on a 2-vCPU VM with jaxlib 0.10.2. The option is set per
function (``jax.jit(compiler_options=)``) and only where the installed XLA knows it; the check
compiles a one-line program on the first call, not at import (a JAX backend created at import would ignore
:func:`wi2sar.doa.finder.low_latency_dispatch`).
"""

from __future__ import annotations

import functools

SMALL_KERNELS = {"xla_cpu_experimental_ynn_fusion_type": ""}


@functools.cache
def supported(options: tuple[tuple[str, str], ...]) -> dict:
    """``options`` as a dict when this XLA accepts all of them, else {}. The answer is kept in the user's cache
    (:mod:`wi2sar.cache`) per jaxlib version: the check compiles a program (~20 ms of each startup)."""
    import jax
    import jaxlib
    import numpy as np

    from wi2sar import cache

    opts = dict(options)
    key = cache.content_key(f"xla-options-v1\0{jaxlib.__version__}\0{jax.default_backend()}\0{options!r}".encode())
    kept = cache.read_bytes("xla-options", key, ".txt")
    if kept in (b"yes", b"no"):
        return opts if kept == b"yes" else {}
    try:
        jax.jit(lambda x: x + 1, compiler_options=opts).lower(np.float32(0)).compile()
        ok = True
    except Exception:  # an older XLA: "No such compile option" (a JaxRuntimeError, not a user error)
        ok = False
    cache.write_bytes("xla-options", key, ".txt", b"yes" if ok else b"no")
    return opts if ok else {}


def jit_small_kernels(fun=None, static_argnames: tuple[str, ...] = ()):
    """``jax.jit`` with :data:`SMALL_KERNELS` (where supported), its programs traced once per content
    (:class:`wi2sar.doa.programs.CachedJit`); use as ``@jit_small_kernels(static_argnames=...)`` or
    ``jit_small_kernels(fun)``."""
    from wi2sar.doa.programs import CachedJit

    def options() -> dict:
        return supported(tuple(sorted(SMALL_KERNELS.items())))

    if fun is None:
        return lambda f: CachedJit(f, tuple(static_argnames), options)
    return CachedJit(fun, tuple(static_argnames), options)


__all__ = ["jit_small_kernels", "supported", "SMALL_KERNELS"]
