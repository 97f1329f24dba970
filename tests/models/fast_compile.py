"""``jit`` for the model parity tests: jax.jit with XLA:CPU's cheap optimisation pipeline; and
``XLA_PIPELINES``, the cheap-xla / default-xla parameters of the tests that run under both.

The tests run tiny networks once or twice, so compiling dominates their time and running them
does not; the checks compare numbers against torch, not XLA's optimisations (the outputs agree
with the default pipeline to float32 rounding)."""

import jax
import pytest

FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True,
                "xla_cpu_use_fusion_emitters": False}

XLA_PIPELINES = [pytest.param(FAST_COMPILE, id="cheap-xla"),
                 pytest.param(None, id="default-xla", marks=pytest.mark.slow)]
"""Parameters (``compiler_options``) of a test whose programs compile under XLA:CPU's cheap
pipeline in `make test` and under the default one in `make test-slow` (marked ``slow``): for
checks that compare programs compiled alike, where the default pipeline only adds compile time."""


def jit(fn, **kwargs):
    """jax.jit(fn, **kwargs) compiled with FAST_COMPILE."""
    return jax.jit(fn, compiler_options=FAST_COMPILE, **kwargs)
