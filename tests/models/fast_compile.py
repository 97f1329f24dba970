"""``jit`` for the model parity tests: jax.jit with XLA:CPU's cheap optimisation pipeline;
``XLA_PIPELINES``, the cheap-xla / default-xla parameters of the tests that run under both; and
``DEFAULT_COMPILE``, the default pipeline for a program of a cheap run.

The tests run tiny networks once or twice, so compiling dominates their time and running them
does not; the checks compare numbers against torch, not XLA's optimisations (the outputs agree
with the default pipeline to float32 rounding)."""

import jax
import pytest

from tests.conftest import CHEAP_XLA_FLAGS


def _option(value: str):
    return {"true": True, "false": False}.get(value, int(value) if value.isdigit() else value)


FAST_COMPILE = {name.removeprefix("--"): _option(value)
                for name, value in (flag.split("=", 1) for flag in CHEAP_XLA_FLAGS.split())}
"""``tests/conftest.CHEAP_XLA_FLAGS`` as ``compiler_options``: one definition of the cheap pipeline."""

DEFAULT_COMPILE = {"xla_backend_optimization_level": 3, "xla_llvm_disable_expensive_passes": False}
"""XLA:CPU's defaults of the cheap pipeline's optimisation flags, as ``compiler_options``: a
program of a cheap `make test` compiled as the default pipeline compiles it (the classic fusion
code generation of the run kept), for a check whose bound holds under the default pipeline's
rounding and which the cheap one's moves past."""

XLA_PIPELINES = [pytest.param(FAST_COMPILE, id="cheap-xla"),
                 pytest.param(None, id="default-xla", marks=pytest.mark.slow)]
"""Parameters (``compiler_options``) of a test whose programs compile under XLA:CPU's cheap
pipeline in `make test` and under the default one in `make test-slow` (marked ``slow``): for
checks that compare programs compiled alike, where the default pipeline only adds compile time."""


def jit(fn, **kwargs):
    """jax.jit(fn, **kwargs) compiled with FAST_COMPILE."""
    return jax.jit(fn, compiler_options=FAST_COMPILE, **kwargs)
