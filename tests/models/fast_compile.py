"""``jit`` for the model parity tests: jax.jit with XLA:CPU's cheap optimisation pipeline.

The tests run tiny networks once or twice, so compiling dominates their time and running them
does not; the checks compare numbers against torch, not XLA's optimisations (the outputs agree
with the default pipeline to float32 rounding)."""

import jax

FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


def jit(fn, **kwargs):
    """jax.jit(fn, **kwargs) compiled with FAST_COMPILE."""
    return jax.jit(fn, compiler_options=FAST_COMPILE, **kwargs)
