"""The closed loop in JAX: the scalar model in a ``lax.scan`` under ``jit``, ``vmap`` over the runs of a
batch, in double precision.  Needs the ``bench`` extra (``pip install -e '.[bench]'``)."""

from __future__ import annotations

from types import SimpleNamespace

import jax

jax.config.update("jax_enable_x64", True)  # the peers compare to 1e-12 m: float32 would not do

import jax.numpy as jnp  # noqa: E402
from jax import lax  # noqa: E402

from pbsm.faces.bench.numpy_model import NumpyModel, scalar_constants  # noqa: E402
from pbsm.faces.bench.scalar_model import make_functions  # noqa: E402

OPS = SimpleNamespace(
    sqrt=jnp.sqrt,
    sin=jnp.sin,
    cos=jnp.cos,
    hypot=jnp.hypot,
    floor=jnp.floor,
    fabs=jnp.abs,
    fmin=jnp.minimum,
    fmax=jnp.maximum,
    copysign=jnp.copysign,
    where=jnp.where,
)


def build(nm: NumpyModel) -> SimpleNamespace:
    """``run(x0, c0, refs, hand, gains, mu) -> tips (n, 2)`` and ``run_batch(..., mus) -> (tips (B, n, 2),
    final states (B, 12))``, jitted (traced and compiled on the first call of each shape)."""
    f = make_functions(scalar_constants(nm), OPS)

    def loop(x0, c0, refs, hand, gains, mu):
        def body(carry, inputs):
            x, c = carry
            ref, hd = inputs
            r = f.tip(x)
            c, p_ref = f.controller(c, x, ref, gains, mu)
            return (f.plant_step(x, p_ref, hd), c), jnp.stack([r[0], r[1]])

        carry = (tuple(x0[i] for i in range(12)), tuple(c0[i] for i in range(10)))
        (x, _), tips = lax.scan(body, carry, (refs, hand))
        return tips, jnp.stack(x)

    run = jax.jit(lambda x0, c0, refs, hand, gains, mu: loop(x0, c0, refs, hand, gains, mu)[0])
    run_batch = jax.jit(jax.vmap(loop, in_axes=(None, None, None, None, None, 1)))
    return SimpleNamespace(run=run, run_batch=run_batch)
