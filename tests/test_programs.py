"""Traced programs kept across processes (wi2sar.doa.programs): the same answers as jax.jit, loaded without tracing."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from wi2sar import resources
from wi2sar.array import load_layout
from wi2sar.doa import estimator as est
from wi2sar.doa import fusion, programs
from wi2sar.doa.finder import DirectionFinder
from wi2sar.template.format import load_template

# one fusion step of a fresh track, in a process of its own: prints the step's summary and how often the fusion's
# Python was traced (the step's body calls fusion._step while it is traced, never when a kept program runs)
_CHILD = r"""
import json, numpy as np
from wi2sar import resources
from wi2sar.array import load_layout
from wi2sar.doa import fusion
from wi2sar.doa.estimator import Packet
from wi2sar.doa.finder import DirectionFinder
from wi2sar.template.format import load_template
traced = [0]
inner = fusion._step
def counting(*a, **k):
    traced[0] += 1
    return inner(*a, **k)
fusion._step = counting
df = DirectionFinder(load_template(resources.template_path("wifi-5g-15cm-measured")),
                     load_layout(resources.layout_path("paper-2024")))
_, pk = df.estimate_batch(np.linspace(-80.0, -55.0, df.layout.n)[None])
tr = df.track(0.0)
e = tr.add_packets(pk, np.eye(3)[None], np.array([[5.0, -3.0, -30.0]]), 1.0)
import sys
print(json.dumps({"traced": traced[0], "mean_ne": np.asarray(e.mean_ne, float).tolist(),
                  "u_world": np.asarray(e.u_world, float).tolist(), "quality": float(e.quality),
                  "scipy_linalg": "scipy.linalg" in sys.modules}))
"""

# a kept program that calls LAPACK (a linear solve), in a process of its own: its answer
_LAPACK_CHILD = r"""
import json, jax.numpy as jnp, numpy as np
from wi2sar.doa.programs import CachedJit
a = np.array([[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]])
x = CachedJit(lambda a, b: jnp.linalg.solve(a, b))(a, np.array([1.0, 2.0, 3.0]))
print(json.dumps(np.asarray(x, float).tolist()))
"""


# a batch with censored antennas, estimated and fused (two steps) in a process of its own, with JAX's async dispatch
# or inline (wi2sar.doa.finder.low_latency_dispatch, as ``wi2sar mission`` runs): a digest of every output's bytes
_DISPATCH_CHILD = r"""
import hashlib, json, sys, numpy as np
from wi2sar.doa.finder import flight_client, low_latency_dispatch
if sys.argv[1] == "inline":
    assert low_latency_dispatch()
flight_client()
from wi2sar import resources
from wi2sar.array import load_layout
from wi2sar.doa.estimator import Packet
from wi2sar.doa.finder import DirectionFinder
from wi2sar.template.format import load_template
df = DirectionFinder(load_template(resources.template_path("wifi-5g-15cm-measured")),
                     load_layout(resources.layout_path("paper-2024")))
rng = np.random.default_rng(7)
rss = rng.uniform(-90.0, -50.0, (8, df.layout.n))
rss[rng.random(rss.shape) < 0.3] = np.nan
rot = np.broadcast_to(np.eye(3), (8, 3, 3))
pos = np.c_[rng.uniform(-40, 40, 8), rng.uniform(-40, 40, 8), np.full(8, -30.0)]
e, pk = df.estimate_batch(rss, rot, -95.0)
tr = df.track(0.0)
ll, nh = np.asarray(pk.ll), np.asarray(pk.n_heard)
a = tr.add_packets(Packet(ll[:2], nh[:2]), rot[:2], pos[:2], 1.0)
b = tr.add_packets(Packet(ll[2:], nh[2:]), rot[2:], pos[2:], 2.0)
h = hashlib.sha256()
for x in (*e, ll, nh, a.u_world, a.mean_ne, a.cov_ne, b.u_world, b.mean_ne, b.cov_ne, [b.quality, tr.radius_m(0.9)]):
    h.update(np.ascontiguousarray(np.asarray(x)).tobytes())
print(json.dumps({"digest": h.hexdigest(), "inline": sys.argv[1] == "inline"}))
"""


def test_inline_dispatch_answers_as_async_dispatch_bit_for_bit(tmp_path):
    """The mission's process runs XLA's programs inline (``wi2sar mission``); design and replay keep JAX's async
    dispatch: the same estimates, fused beliefs and radius, byte for byte."""
    out = {}
    for mode in ("async", "inline"):
        env = dict(os.environ, WI2SAR_CACHE=str(tmp_path), JAX_ENABLE_X64="1")
        p = subprocess.run([sys.executable, "-c", _DISPATCH_CHILD, mode], capture_output=True, text=True, env=env,
                           check=True, timeout=300)
        out[mode] = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["inline"]["inline"] and not out["async"]["inline"]
    assert out["inline"]["digest"] == out["async"]["digest"]


def _child(cache_dir, script: str = _CHILD):
    env = dict(os.environ, WI2SAR_CACHE=str(cache_dir), JAX_ENABLE_X64="1")
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, check=True)
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def finder():
    return DirectionFinder(load_template(resources.template_path("wifi-5g-15cm-measured")),
                           load_layout(resources.layout_path("paper-2024")))


def test_a_second_process_runs_the_kept_program_without_tracing_and_gets_the_same_answer(tmp_path):
    first = _child(tmp_path)
    assert first["traced"] >= 1  # an empty cache: traced (the count can see a trace)
    assert any(p.suffix == ".bin" for p in (tmp_path / "programs").iterdir())
    second = _child(tmp_path)
    assert second["traced"] == 0  # loaded, not traced
    assert second["mean_ne"] == first["mean_ne"] and second["u_world"] == first["u_world"]
    assert second["quality"] == first["quality"]
    # the kept fusion step calls no LAPACK routine: its lowering did not import scipy.linalg (0.2-0.3 s of startup)
    assert second["scipy_linalg"] is False


def test_a_kept_program_that_calls_lapack_is_lowered_with_its_kernels(tmp_path):
    want = np.linalg.solve([[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]], [1.0, 2.0, 3.0])
    exported = _child(tmp_path, _LAPACK_CHILD)  # exported now (an empty cache)
    loaded = _child(tmp_path, _LAPACK_CHILD)  # read back: its lowering initializes the LAPACK kernels first
    assert len(list((tmp_path / "programs").glob("*.bin"))) == 1
    np.testing.assert_allclose(exported, want, rtol=1e-12)
    np.testing.assert_allclose(loaded, want, rtol=1e-12)


def test_kept_programs_answer_as_jax_jit_bit_for_bit(finder, tmp_path, monkeypatch):
    monkeypatch.setenv("WI2SAR_CACHE", str(tmp_path))
    rng = np.random.default_rng(3)
    rss = rng.uniform(-90.0, -50.0, (8, finder.layout.n))
    rss[rng.random(rss.shape) < 0.3] = np.nan
    floor, rot = np.full(8, -95.0), np.broadcast_to(np.eye(3), (8, 3, 3))
    kept = programs.CachedJit(est.estimate_batch._fun, ("params", "look_weight"))
    plain = jax.jit(est.estimate_batch._fun, static_argnames=("params", "look_weight"))
    for lw in (1.0, 0.5):
        a = jax.tree_util.tree_leaves(kept(finder.table, rss, floor, rot, est.DEFAULT_PARAMS, look_weight=lw))
        b = jax.tree_util.tree_leaves(plain(finder.table, rss, floor, rot, est.DEFAULT_PARAMS, look_weight=lw))
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert len(list((tmp_path / "programs").glob("*.bin"))) == 2  # one program per static look weight

    _, pk = finder.estimate_batch(rss, rot)
    pos = np.c_[rng.uniform(-40, 40, 8), rng.uniform(-40, 40, 8), np.full(8, -30.0)]
    st = fusion.init(pos[0, :2], pos[0], 0.0, 0.0, finder.noise.prior_bins_deg, finder.noise.prior_logp, 10.0, 49)
    rows = fusion.packet_rows(np.asarray(pk.ll), rot, pos, np.asarray(pk.n_heard), 1.0, np.float32)
    p = finder.fusion_params
    step = programs.CachedJit(fusion.step._fun, ("params",), fusion.step._options_fn)
    plain_step = jax.jit(fusion.step._fun, static_argnames=("params",), compiler_options=fusion.step._options())
    a = jax.tree_util.tree_leaves(step(st, finder.table.neigh, rows, p))
    b = jax.tree_util.tree_leaves(plain_step(st, finder.table.neigh, rows, params=p))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_a_source_change_is_a_new_program_and_traced_calls_use_jit(finder, tmp_path, monkeypatch):
    monkeypatch.setenv("WI2SAR_CACHE", str(tmp_path))
    rss = np.linspace(-85.0, -60.0, finder.layout.n)[None]
    args = (finder.table, rss, np.full(1, -95.0), np.eye(3)[None])
    programs.CachedJit(est.estimate_batch._fun, ("params", "look_weight"))(*args)
    monkeypatch.setattr(programs, "_source_digest", lambda: "an edited wi2sar")
    programs.CachedJit(est.estimate_batch._fun, ("params", "look_weight"))(*args)
    assert len(list((tmp_path / "programs").glob("*.bin"))) == 2

    # under grad (the layout optimizer differentiates through the estimator) the call is jax.jit's, not a program
    kept = programs.CachedJit(est.estimate_batch._fun, ("params", "look_weight"))

    def loss(offset):
        return kept(finder.table, rss + offset, np.full(1, -95.0), np.eye(3)[None])[0].quality.sum()

    g = jax.grad(loss)(0.0)
    eps = 1e-2
    fd = (loss(eps) - loss(-eps)) / (2 * eps)
    assert np.isfinite(float(g)) and abs(float(g) - float(fd)) < 1e-2 + 0.05 * abs(float(fd))


def test_with_caching_off_nothing_is_kept_and_the_answer_is_the_same(finder, tmp_path, monkeypatch):
    rss = np.linspace(-85.0, -60.0, finder.layout.n)[None]
    args = (finder.table, rss, np.full(1, -95.0), np.eye(3)[None])
    monkeypatch.setenv("WI2SAR_CACHE", str(tmp_path))
    on = programs.CachedJit(est.estimate_batch._fun, ("params", "look_weight"))(*args)
    monkeypatch.setenv("WI2SAR_CACHE", "off")
    off = programs.CachedJit(est.estimate_batch._fun, ("params", "look_weight"))(*args)
    for x, y in zip(jax.tree_util.tree_leaves(on), jax.tree_util.tree_leaves(off), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert not (tmp_path / "off").exists() and len(list((tmp_path / "programs").glob("*.bin"))) == 1


def test_the_neighbour_table_read_back_from_the_cache_is_the_one_computed(tmp_path, monkeypatch):
    from wi2sar.doa.grid import fibonacci, neighbour_table

    dirs = fibonacci(400, -60.0)
    monkeypatch.setenv("WI2SAR_CACHE", "off")
    fresh = neighbour_table(dirs)
    monkeypatch.setenv("WI2SAR_CACHE", str(tmp_path))
    first, again = neighbour_table(dirs), neighbour_table(dirs)
    assert len(list((tmp_path / "neighbours").glob("*.npz"))) == 1
    for a, b, c in zip(fresh, first, again, strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b)) and np.array_equal(np.asarray(a), np.asarray(c))
    assert not np.array_equal(np.asarray(neighbour_table(dirs[::-1]).idx), np.asarray(first.idx))


def test_a_damaged_kept_program_is_logged_counted_and_exported_again(finder, tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("WI2SAR_CACHE", str(tmp_path))
    rss = np.linspace(-85.0, -60.0, finder.layout.n)[None]
    args = (finder.table, rss, np.full(1, -95.0), np.eye(3)[None])
    first = programs.CachedJit(est.estimate_batch._fun, ("params", "look_weight"))(*args)
    (entry,) = (tmp_path / "programs").glob("*.bin")
    entry.write_bytes(b"not a program")
    before = dict(programs.counters)
    with caplog.at_level("WARNING", logger="wi2sar.doa.programs"):
        again = programs.CachedJit(est.estimate_batch._fun, ("params", "look_weight"))(*args)
    assert programs.counters["damaged"] == before["damaged"] + 1
    assert programs.counters["exported"] == before["exported"] + 1
    assert "did not load" in caplog.text
    assert entry.read_bytes() != b"not a program"  # kept again, whole
    for x, y in zip(jax.tree_util.tree_leaves(first), jax.tree_util.tree_leaves(again), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_a_program_that_cannot_be_kept_is_logged_and_still_answers(tmp_path, monkeypatch, caplog):
    from typing import NamedTuple

    class Unregistered(NamedTuple):  # an output type no one registered for serialization
        a: jax.Array

    monkeypatch.setenv("WI2SAR_CACHE", str(tmp_path))
    before = programs.counters["not_exportable"]
    with caplog.at_level("WARNING", logger="wi2sar.doa.programs"):
        out = programs.CachedJit(lambda x: Unregistered(x * 2.0))(np.arange(3.0))
    np.testing.assert_array_equal(np.asarray(out.a), [0.0, 2.0, 4.0])
    assert programs.counters["not_exportable"] == before + 1 and "cannot be kept" in caplog.text


def test_a_damaged_cached_table_is_logged_and_computed_again(tmp_path, monkeypatch, caplog):
    from wi2sar import cache

    monkeypatch.setenv("WI2SAR_CACHE", str(tmp_path))
    made = cache.cached_arrays("t", "k", lambda: (np.arange(4.0),))
    (tmp_path / "t" / "k.npz").write_bytes(b"damaged")
    with caplog.at_level("WARNING", logger="wi2sar.cache"):
        again = cache.cached_arrays("t", "k", lambda: (np.arange(4.0),))
    assert "damaged" in caplog.text and np.array_equal(made[0], again[0])
    assert np.array_equal(np.load(tmp_path / "t" / "k.npz")["a0"], np.arange(4.0))  # kept again


def test_the_estimator_table_read_back_from_the_cache_is_the_one_built(finder, tmp_path, monkeypatch):
    monkeypatch.setenv("WI2SAR_CACHE", str(tmp_path))
    tpl, lay, nz = finder.template, finder.layout, finder.noise
    args = (lay.look_dirs(), np.eye(3), nz.sigma_for(lay.tags), nz.bias_for(lay.tags), nz.prior_bins_deg,
            nz.prior_logp)
    built = est.make_table(est.make_beam(tpl, lay.look_dirs()), *args[2:])
    first, again = est.cached_table(tpl, *args), est.cached_table(tpl, *args)
    assert len(list((tmp_path / "tables").glob("*.npz"))) == 1
    want = jax.tree_util.tree_leaves(built)
    for table in (first, again):
        assert jax.tree_util.tree_structure(table) == jax.tree_util.tree_structure(built)
        for x, y in zip(jax.tree_util.tree_leaves(table), want, strict=True):
            assert np.asarray(x).dtype == np.asarray(y).dtype
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    other = est.cached_table(tpl, *args[:3], np.asarray(args[3]) + 0.5, *args[4:])  # other offsets: another table
    assert len(list((tmp_path / "tables").glob("*.npz"))) == 2
    assert not np.array_equal(np.asarray(other.gains), np.asarray(first.gains))
