"""XLA:CPU compile options for jitted calls made of many small kernels (the fusion step's 49 x 49 cells).

Recent XLA:CPU hands reductions and small products to YNNPACK fusions; on a 2,401-cell step each is a library call
that costs more than its arithmetic. Measured on a 2-core VM (one fusion step, one packet, 3,000 calls, two runs
each): p50 0.23-0.31 ms with them off against 0.48-0.50 ms on. The batched estimator, whose products are large,
keeps XLA's default (an 8,192-packet batch, two runs each: 55k and 41k snapshots/s on against 35k and 28k off). The
option is set per function (``jax.jit(compiler_options=)``) and only where the installed XLA knows it; the check
compiles a one-line program on the first call, not at import (a JAX backend created at import would ignore
:func:`wi2sar.doa.finder.low_latency_dispatch`).
"""

from __future__ import annotations

import functools

SMALL_KERNELS = {"xla_cpu_experimental_ynn_fusion_type": ""}


@functools.cache
def supported(options: tuple[tuple[str, str], ...]) -> dict:
    """``options`` as a dict when this XLA accepts all of them, else {}."""
    import jax
    import numpy as np

    opts = dict(options)
    try:
        jax.jit(lambda x: x + 1, compiler_options=opts).lower(np.float32(0)).compile()
    except Exception:  # an older XLA: "No such compile option" (a JaxRuntimeError, not a user error)
        return {}
    return opts


class _Lazy:
    """``jax.jit(fun, compiler_options=..., **kwargs)`` built on the first call."""

    def __init__(self, fun, options: dict, kwargs: dict):
        self._fun, self._options, self._kwargs = fun, tuple(sorted(options.items())), kwargs
        self._jitted = None
        functools.update_wrapper(self, fun)

    def _get(self):
        if self._jitted is None:
            import jax

            self._jitted = jax.jit(self._fun, compiler_options=supported(self._options) or None, **self._kwargs)
        return self._jitted

    def __call__(self, *args, **kwargs):
        return self._get()(*args, **kwargs)

    def lower(self, *args, **kwargs):
        return self._get().lower(*args, **kwargs)


def jit_small_kernels(fun=None, **kwargs):
    """``jax.jit`` with :data:`SMALL_KERNELS` (where supported); use as ``@jit_small_kernels(static_argnames=...)``
    or ``jit_small_kernels(fun)``."""
    if fun is None:
        return lambda f: _Lazy(f, SMALL_KERNELS, kwargs)
    return _Lazy(fun, SMALL_KERNELS, kwargs)


__all__ = ["jit_small_kernels", "supported", "SMALL_KERNELS"]
