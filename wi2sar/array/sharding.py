"""Data-parallel batches over all local JAX devices (one CPU here; several GPUs or a jax.distributed job there).

``sharded_map(fn, *batched)`` pads the leading (batch) axis to a multiple of the device count, lays it out
over a 1-D ``Mesh`` with ``NamedSharding(mesh, P("batch"))`` and runs ``fn`` under ``jax.shard_map``, so each
device computes its slice; other arguments (``replicated``) are copied to every device. ``fn`` must act
independently per batch row (a vmapped kernel, random keys derived per row), which makes the result
identical for any number of devices.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

AXIS = "batch"


def batch_mesh(devices=None) -> Mesh:
    """1-D mesh over ``devices`` (default: every device of every process, jax.devices())."""
    devs = np.asarray(jax.devices() if devices is None else devices)
    return Mesh(devs.reshape(-1), (AXIS,))


def _pad(x, n_pad: int):
    if n_pad == 0:
        return x
    pad = [(0, n_pad)] + [(0, 0)] * (x.ndim - 1)
    return jnp.pad(x, pad, mode="edge")


def sharded_map(fn: Callable, *batched, replicated: tuple = (), mesh: Mesh | None = None):
    """``fn(*batched_slices, *replicated)`` over the batch axis, sharded over ``mesh``; outputs trimmed.

    batched: arrays (B, ...) with a common B; replicated: pytrees passed whole to every shard.
    Returns fn's output pytree with leading axis B.
    """
    mesh = mesh or batch_mesh()
    n_dev = mesh.devices.size
    b = batched[0].shape[0]
    n_pad = (-b) % n_dev
    sharding = NamedSharding(mesh, P(AXIS))
    xs = [jax.device_put(_pad(jnp.asarray(x), n_pad), sharding) for x in batched]
    rep = jax.device_put(replicated, NamedSharding(mesh, P()))
    out = _run(fn, mesh, len(xs))(*xs, *rep)
    return jax.tree_util.tree_map(lambda y: y[:b], out)


@partial(jax.jit, static_argnums=(0, 1, 2))
def _jitted(fn, mesh, n_batched, *args):
    specs = (P(AXIS),) * n_batched + (P(),) * (len(args) - n_batched)
    return jax.shard_map(fn, mesh=mesh, in_specs=specs, out_specs=P(AXIS))(*args)


def _run(fn, mesh, n_batched):
    return partial(_jitted, fn, mesh, n_batched)
