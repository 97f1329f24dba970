"""Shared test fixtures: seeded PRNG keys, strict dtype promotion, offline Hugging Face."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_numpy_dtype_promotion", "strict")


@pytest.fixture
def key():
    """A fixed PRNG key: tests are deterministic."""
    return jax.random.PRNGKey(0)


@pytest.fixture
def rng():
    """A fixed numpy Generator."""
    return np.random.default_rng(0)
