"""Batching realisations so that results never depend on batch size.

Realisation i's key is ``fold_in(base_key, i)``. That alone does not make results
bit-identical across batch sizes on CPU: XLA's vectorised transcendental functions pick
their code path per SIMD group of lanes (measured: last-bit differences, ~1e-9 m in an ECEF
solve, for the same realisation next to different neighbours). So realisations are always
computed in fixed **blocks** of ``BLOCK`` consecutive indices, ``[bB, (b+1)B)``, each block
one ``vmap``, blocks mapped sequentially (``lax.map``) or sharded across devices. Asking for
any subset of realisations computes the whole blocks that contain them, and realisation i
always sits at lane ``i mod B`` beside the same neighbours: bit-identical in any batch.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from tacmc.process import env_int

# realisations per vmapped block, the unit of reproducibility
BLOCK = env_int("TACMC_BLOCK", 16, 1, 1024)


def realisation_key(base_key, i):
    """Key of realisation i (int or traced int)."""
    return jax.random.fold_in(base_key, i)


def blocks_for(indices, block: int = BLOCK) -> np.ndarray:
    """Sorted unique block numbers covering the realisation indices."""
    idx = np.asarray(indices, dtype=np.int64).ravel()
    if idx.size == 0 or idx.min() < 0:
        raise ValueError("realisation indices must be a non-empty set of integers >= 0")
    return np.unique(idx // block)


def map_blocks(fn, base_key, block_ids, block: int = BLOCK, work: int = 1):
    """Apply ``fn(key) -> pytree`` to every realisation of the given blocks, ``work`` blocks
    at a time (one vmap of ``work × block`` lanes, as the engine's chunk program advances
    them: :data:`tacmc.mc.engine.WORK_BLOCKS`).

    Returns the stacked outputs with a leading axis of ``len(block_ids) * block``
    realisations, ordered by block then lane, and the realisation indices of those rows.
    Call under ``jax.jit``; ``block_ids`` is a concrete array.
    """
    block_ids = jnp.asarray(block_ids, dtype=jnp.int64)
    if block_ids.shape[0] == 1:
        # XLA inlines a loop of trip count 1 and fuses it differently, which changes the
        # last bits: always map over at least two blocks (the extra one is dropped)
        out = map_blocks(fn, base_key, jnp.concatenate([block_ids, block_ids + 1]), block,
                         work)
        return jax.tree.map(lambda x: x[:block], out)
    lanes = jnp.arange(block, dtype=jnp.int64)

    def one_block(b):
        keys = jax.vmap(lambda j: realisation_key(base_key, b * block + j))(lanes)
        return jax.vmap(fn)(keys)

    out = jax.lax.map(one_block, block_ids, batch_size=work if work > 1 else None)
    return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), out)


def run_realisations(fn, base_key, indices, block: int = BLOCK):
    """``fn`` over exactly the realisations ``indices`` (computing whole blocks); returns the
    outputs stacked in the order of ``indices``. Jit-compiles once per number of blocks."""
    indices = np.asarray(indices, dtype=np.int64).ravel()
    ids = blocks_for(indices, block)
    out = jax.jit(lambda k: map_blocks(fn, k, ids, block))(base_key)
    rows = np.searchsorted(ids, indices // block) * block + indices % block
    return jax.tree.map(lambda x: x[rows], out)
