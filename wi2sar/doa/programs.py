"""Jitted programs traced once per content and kept in the user's cache (:mod:`wi2sar.cache`), with ``jax.export``.

JAX caches compiled executables across processes (:func:`wi2sar.mission.loop.enable_compile_cache`) but traces the
Python again in every process: a mission's startup traced the fusion step at its four padded sizes, the batched
estimator at two and the table builders once each, about 1.5 s of a 2-3 s startup on a 2-vCPU VM. A
:class:`CachedJit` exports each (argument shapes, static arguments) to StableHLO the first time, keeps it under a
key that hashes the whole ``wi2sar`` source, the JAX version, ``jax_enable_x64``, the function and its argument
signature, and later processes deserialize it instead of tracing (a stale program is never read: any source edit
changes the key). An entry that does not deserialize, or a program that cannot be exported, is logged (this
module's logger) and counted in :data:`counters`; the call then runs as ``jax.jit`` would.

Every concrete call runs the exported program, cold or warm (the same StableHLO, so the same answers in every
process; tests/test_programs.py checks them against ``jax.jit`` of the function, bit for bit). Calls made while
tracing (``grad``, ``vmap``, an outer ``jit``: the layout optimizer) run ``jax.jit`` of the function, as before.
With caching off (``WI2SAR_CACHE=off``), or where export is unavailable (no ``flatbuffers``), every call runs
``jax.jit``.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import logging
import threading
from pathlib import Path

import jax
import jaxlib
import numpy as np

_KIND = "programs"
_LAPACK = b"lapack_"  # in the serialized module: a custom call of JAX's LAPACK kernels (lapack_<routine>_ffi)
_log = logging.getLogger(__name__)
counters = {"loaded": 0, "exported": 0, "damaged": 0, "not_exportable": 0}  # this process's programs, by outcome
_pending: list[type] = []
_registered: set[type] = set()


def register_outputs(*types: type) -> None:
    """Name NamedTuple types that appear in programs' arguments or outputs, so their exports serialize (registered
    with ``jax.export`` at the first export or load)."""
    _pending.extend(types)


def _register_pending() -> None:
    from jax import export

    while _pending:
        t = _pending.pop()
        if t not in _registered:
            export.register_namedtuple_serialization(t, serialized_name=f"{t.__module__}.{t.__qualname__}")
            _registered.add(t)


@functools.cache
def _source_digest() -> str:
    """sha256 of every module of the installed ``wi2sar`` package (path and bytes), once per process."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()


@functools.cache
def _has_serializer() -> bool:
    try:
        import flatbuffers  # noqa: F401 -- jax.export's serializer needs it
    except ImportError:
        return False
    return True


try:
    from jax._src.core import trace_state_clean as _trace_state_clean  # no grad, vmap or outer jit is tracing
except ImportError:  # a JAX without it: every call is jax.jit's
    def _trace_state_clean() -> bool:
        return False


_calling = threading.local()  # .plain: this thread is lowering kept programs that call no LAPACK routine


def _skip_lapack_init() -> None:
    """Lowering a call of an exported program initializes JAX's LAPACK kernels first, which imports scipy.linalg
    (0.2-0.3 s of a mission's startup) even for a program that calls none of them. Wrapped here so that it is
    skipped while this thread lowers kept programs with no LAPACK call in them (:meth:`CachedJit.__call__`);
    every other lowering initializes them as before. A JAX without this hook is left alone."""
    try:
        from jax._src.export import _export
    except ImportError:
        return
    orig = getattr(_export, "_ensure_backends_initialized", None)
    if orig is None or getattr(orig, "_wi2sar", False):
        return

    def ensure(platforms):
        if not getattr(_calling, "plain", False):
            orig(platforms)

    ensure._wi2sar = True
    _export._ensure_backends_initialized = ensure


_skip_lapack_init()


class CachedJit:
    """``jax.jit(fun, static_argnames=..., compiler_options=...)`` whose concrete calls run programs traced once
    per content (module docstring). ``options``: a callable returning the compiler options (None: XLA's), read at
    the first call.

    A concrete call goes through ``jax.jit`` of a stand-in whose trace is one call of the kept program: JAX's own
    dispatch (its C++ cache by argument shapes, static arguments and dtypes) picks the program, so a call costs
    what a ``jax.jit`` call costs, and a new shape traces the stand-in (the kept program loaded, or exported once)."""

    def __init__(self, fun, static_argnames: tuple[str, ...] = (), options=None):
        self._fun = fun
        self._statics = tuple(static_argnames)
        self._options_fn = options
        self._opts = None
        self._jitted = None
        self._kept = None
        self._sig = inspect.signature(fun)
        functools.update_wrapper(self, fun)

        def stand_in(*args, **kwargs):  # the function's signature, so jax.jit finds static arguments by position too
            return self._stand_in(*args, **kwargs)

        self._stand = functools.update_wrapper(stand_in, fun)

    def _options(self):
        if self._opts is None:
            self._opts = (self._options_fn() if self._options_fn is not None else None) or {}
        return self._opts or None

    def _get(self):
        """``jax.jit`` of the function (traced calls, and the fallback)."""
        if self._jitted is None:
            self._jitted = jax.jit(self._fun, static_argnames=self._statics or None, compiler_options=self._options())
        return self._jitted

    def __call__(self, *args, **kwargs):
        if self._kept is None:  # decided at the first call: kept programs, or jax.jit alone (caching off)
            from wi2sar.cache import cache_dir

            use = _has_serializer() and cache_dir(_KIND) is not None
            self._kept = jax.jit(self._stand, static_argnames=self._statics or None,
                                 compiler_options=self._options()) if use else False
        if self._kept is False or not _trace_state_clean():
            return self._get()(*args, **kwargs)
        _calling.plain = True  # cleared by a kept program that calls LAPACK, when it is traced (_stand_in)
        try:
            return self._kept(*args, **kwargs)
        finally:
            _calling.plain = False

    def _stand_in(self, *args, **kwargs):
        """Traced by ``jax.jit`` once per argument signature: the kept program for it, called (else the function).
        Arguments by name (positional ones too), the static ones apart."""
        bound = self._sig.bind(*args, **kwargs).arguments
        static = {k: v for k, v in bound.items() if k in self._statics}
        dyn = {k: v for k, v in bound.items() if k not in self._statics}
        leaves, tree = jax.tree_util.tree_flatten(dyn)
        avals = [(x.aval.shape, x.aval.dtype, bool(x.aval.weak_type)) for x in leaves]
        exp = self._program(tree, tuple(static.items()), avals)
        if isinstance(exp, Exception):  # not exportable: traced here (an error of the function itself raises now)
            out = self._fun(**dyn, **static)
            counters["not_exportable"] += 1
            _log.warning("%s cannot be kept (%s: %s); it is traced in every process", self._fun.__qualname__,
                         type(exp).__name__, exp)
            return out
        exp, lapack = exp
        if lapack:  # its lowering initializes JAX's LAPACK kernels (_skip_lapack_init)
            _calling.plain = False
        return exp.call(*leaves)

    def _program(self, tree, st, avals):
        """The exported program for these arguments, from the cache, else exported now and kept, and whether it calls
        a LAPACK routine; the exception where it cannot be kept (an output type not registered)."""
        from jax import export

        from wi2sar import cache

        _register_pending()
        h = hashlib.sha256(b"wi2sar-programs-v2\0")
        for part in (_source_digest(), jax.__version__, jaxlib.__version__,
                     str(jax.config.jax_enable_x64), jax.default_backend(),
                     f"{self._fun.__module__}.{self._fun.__qualname__}", repr(st), str(tree),
                     repr([(s, str(d), w) for s, d, w in avals])):
            h.update(part.encode() + b"\0")
        key = h.hexdigest()[:40]
        data = cache.read_bytes(_KIND, key, ".bin")
        if data is not None:
            try:
                exp = export.deserialize(bytearray(data))
                counters["loaded"] += 1
                return exp, _LAPACK in data
            except Exception as exc:  # noqa: BLE001 -- a damaged or foreign entry: exported again below
                counters["damaged"] += 1
                _log.warning("kept program %s (%s) did not load (%s: %s); exporting it again", key,
                             self._fun.__qualname__, type(exc).__name__, exc)
        fun, statics = self._fun, dict(st)

        def flat(*leaves):
            return fun(**jax.tree_util.tree_unflatten(tree, leaves), **statics)

        try:
            exp = export.export(jax.jit(flat))(*[jax.ShapeDtypeStruct(s, d, weak_type=w) for s, d, w in avals])
            data = exp.serialize()
        except Exception as exc:  # noqa: BLE001 -- not serializable (an output type not registered): the caller traces
            return exc
        counters["exported"] += 1
        data = bytes(data)
        cache.write_bytes(_KIND, key, ".bin", data)
        return exp, _LAPACK in data


def on_device(x, dtype) -> jax.Array:
    """``x`` (array-like) as a device array of ``dtype``, converted on the host (the same rounding). ``jnp.asarray``
    of a host array compiles a one-operation program (a conversion or a copy) per shape and dtype in every
    process: 10-25 ms each, about 15 of them in a mission's startup before this."""
    return jax.device_put(np.asarray(x, dtype=np.dtype(dtype)))


def cached_jit(fun=None, *, static_argnames: tuple[str, ...] = (), options=None):
    """:class:`CachedJit` as a decorator: ``@cached_jit`` or ``@cached_jit(static_argnames=(...))``."""
    if fun is None:
        return lambda f: CachedJit(f, static_argnames, options)
    return CachedJit(fun, static_argnames, options)


__all__ = ["CachedJit", "cached_jit", "counters", "on_device", "register_outputs"]
