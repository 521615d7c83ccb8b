"""Compiled programs whose configuration numbers are arguments, not constants.

``jax.jit`` of a function closed over a configuration bakes every number it reads into the
compiled program: two sweep cells that differ only in a lever arm, a noise density or a
mounting angle would each compile anew (20–40 s for a study on 2 cores). :func:`lifted`
traces the function once to a jaxpr, whose closed-over arrays are its *constants*, and runs
the jaxpr under one jitted evaluator that takes those constants as ordinary arguments. Two
configurations whose jaxprs have the same structure (same operations, shapes and literal
scalars) then share one compiled program: in the same process through the cache below, in a
new process through JAX's persistent compilation cache, whose key is the program text.

What stays compiled in: anything that shapes the program (rates, durations, chunk and
decimation lengths, delay-line capacity, state layout, model choices) and numbers that
enter as Python or NumPy scalars during tracing (they become literals of the jaxpr). The
modules build their configuration arrays (``jnp.asarray``) before tracing so that numbers
reach the program as constants; ``tests/mc/test_programs.py`` pins which configuration keys do
so.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict

import jax
import numpy as np

_CACHE: OrderedDict[str, object] = OrderedDict()
# how often each cached program's evaluator was traced: jit traces once per new argument
# signature, so a count that does not grow means no new compilation
_TRACES: dict[int, int] = {}
_CACHE_SIZE = 16  # programs kept per process (a sweep reuses one per cell shape)


def trace(fn, *args):
    """(closed jaxpr, output tree) of ``fn(*args)``: the program and its constants."""
    closed, out_shape = jax.make_jaxpr(fn, return_shape=True)(*args)
    return closed, jax.tree.structure(out_shape)


def structure(closed) -> str:
    """The program without its top-level constants' values: equal strings, one compiled
    program. (The printed jaxpr names every constant's dtype and shape.) Constants that stay
    inside a nested sub-program (``jax.jit`` inside the traced function keeps its own) are
    compiled in, so their values are part of the structure: a digest of them is appended."""
    nested = hashlib.sha256()
    for c in _nested_consts(closed.jaxpr):
        a = np.asarray(c)
        nested.update(f"{a.dtype}{a.shape}".encode())
        nested.update(a.tobytes())
    return f"{closed.jaxpr}|nested {nested.hexdigest()}"


def _nested_consts(jaxpr):
    """Constants carried by the sub-programs of a jaxpr (depth first)."""
    for eqn in jaxpr.eqns:
        for v in eqn.params.values():
            for sub in (v if isinstance(v, (tuple, list)) else (v,)):
                if hasattr(sub, "consts") and hasattr(sub, "jaxpr"):  # a closed jaxpr
                    yield from sub.consts
                    yield from _nested_consts(sub.jaxpr)
                elif hasattr(sub, "eqns"):  # an open jaxpr
                    yield from _nested_consts(sub)


def lifted(fn, *example_args):
    """(program, constants, reused): ``program(constants, *args)`` computes ``fn(*args)``
    for arguments shaped as ``example_args``, with fn's constants as arguments; ``reused``:
    the compiled part came from this process's cache (an earlier cell of the same shape).

    The compiled part is shared by every function whose :func:`structure` is the same (the
    same study with other numbers); it sees only flat lists of arrays, so pytree classes
    made per build (the engine's carries) do not make it retrace. Give each device its own
    copy of the constants (``jax.device_put``) to run there."""
    closed, out_tree = trace(fn, *example_args)
    key = structure(closed)
    compiled = _CACHE.get(key)
    reused = compiled is not None
    if compiled is None:
        jaxpr = closed.jaxpr

        def evaluate(consts, flat):
            _TRACES[id(compiled)] = _TRACES.get(id(compiled), 0) + 1  # at trace time only
            return jax.core.eval_jaxpr(jaxpr, consts, *flat)

        compiled = jax.jit(evaluate)
        _CACHE[key] = compiled
        while len(_CACHE) > _CACHE_SIZE:
            _TRACES.pop(id(_CACHE.popitem(last=False)[1]), None)
    else:
        _CACHE.move_to_end(key)

    def program(consts, *args):
        return jax.tree.unflatten(out_tree, compiled(consts, jax.tree.leaves(args)))

    program.compiled = compiled
    return program, list(closed.consts), reused


def traces(compiled) -> int:
    """How many times a cached program's evaluator has been traced (once per argument
    signature it was compiled for)."""
    return _TRACES.get(id(compiled), 0)
