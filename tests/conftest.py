"""Shared test fixtures: seeded PRNG keys, strict dtype promotion, offline Hugging Face, and what
several modules read, made once per pytest session: the built-in cases and the tiny metric models."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true")

NO_FUSION_EMITTERS = "--xla_cpu_use_fusion_emitters=false"
"""XLA:CPU's classic loop-fusion code generation instead of its MLIR fusion emitters: a third or
more less compile time for the rasterizer's programs, whose code runs as fast to 1.3x slower at
the default optimisation level and about twice as fast under the cheap pipeline; outputs equal to
float32 rounding."""

CHEAP_XLA_FLAGS = ("--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true "
                   + NO_FUSION_EMITTERS)
"""XLA:CPU's cheap compile pipeline as flags (``tests/models/fast_compile.FAST_COMPILE``'s form)."""

TEST_XLA = os.environ.get("SCULPTJAX_TEST_XLA", "default")
"""``cheap`` (what `make test` sets): every program of the run compiles under ``CHEAP_XLA_FLAGS``;
``default`` (`make test-slow`, a plain pytest): under XLA:CPU's default pipeline."""
if TEST_XLA not in ("cheap", "default"):
    raise RuntimeError(f"SCULPTJAX_TEST_XLA={TEST_XLA!r}: expected 'cheap' or 'default'")
if TEST_XLA == "cheap" and CHEAP_XLA_FLAGS not in os.environ["XLA_FLAGS"]:
    os.environ["XLA_FLAGS"] = f"{os.environ['XLA_FLAGS']} {CHEAP_XLA_FLAGS}".strip()

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_numpy_dtype_promotion", "strict")


def pytest_configure(config):
    """``SCULPTJAX_TEST_PROFILE=FILE`` records each test's CPU time and XLA compilations
    (tests/compile_profile.py); off by default."""
    path = os.environ.get("SCULPTJAX_TEST_PROFILE")
    if path:
        from tests.compile_profile import CompileProfile

        config.pluginmanager.register(CompileProfile(path), "sculptjax-compile-profile")


def pytest_collection_modifyitems(config, items):
    """Modules marked ``heavy`` first, each module's tests kept together and in order: with xdist's
    ``--dist loadscope`` the long modules then start at once and the short ones fill in at the end,
    so the workers finish together. (``slow`` tests are another matter: `make test` leaves them out,
    `make test-slow` runs them.)"""
    first = {item.module for item in items if item.get_closest_marker("heavy") is not None}
    items.sort(key=lambda item: item.module not in first)  # a stable sort keeps the order within each


def assert_programs_agree(got, want) -> None:
    """Two programs' outputs that agree bit for bit under XLA:CPU's default pipeline (a subset of
    a render's outputs, a compaction of its triangles): exactly there (the ``default_xla`` tests,
    which `make test-slow` runs under it), to float32 rounding under the cheap one, whose code
    generation rounds each program its own way (to a few ulps of the array's largest value);
    integer and boolean arrays exactly under both."""
    got, want = np.asarray(got), np.asarray(want)
    if TEST_XLA == "default" or not np.issubdtype(want.dtype, np.floating):
        np.testing.assert_array_equal(got, want)
    else:
        eps = float(np.finfo(want.dtype).eps)
        scale = float(np.abs(want).max()) if want.size else 0.0
        np.testing.assert_allclose(got, want, rtol=4 * eps, atol=8 * eps * scale)


@pytest.fixture(scope="session", autouse=True)
def one_torch_thread():
    """torch on one intra-op thread for the whole run: its references are tiny networks whose ops
    gain nothing from more threads, and with one pytest worker per core its waiting threads spin,
    so the same forward pass costs several times the CPU."""
    import torch

    torch.set_num_threads(1)


@pytest.fixture
def key():
    """A fixed PRNG key: tests are deterministic."""
    return jax.random.PRNGKey(0)


@pytest.fixture
def rng():
    """A fixed numpy Generator."""
    return np.random.default_rng(0)


@pytest.fixture(scope="session")
def builtin_cases(tmp_path_factory):
    """Manifest of the built-in cases at 64² (photo, mask, background, mesh per category); read-only."""
    from sculptjax.demo.builtin_cases import write_builtin_cases

    return write_builtin_cases(tmp_path_factory.mktemp("builtin_cases"), size=64)


@pytest.fixture(scope="session")
def tiny_folders(tmp_path_factory):
    """Tiny random DINO / CLIP / MiDaS folders, saved by transformers once per session:
    ({name: folder}, {name: torch model}); read-only (the metric and pipeline tests share them)."""
    from tests.metrics.helpers import clip_folder, dpt_folder, vit_folder

    root = tmp_path_factory.mktemp("metric_models")
    refs = {"dino": vit_folder(root / "dino", seed=1), "clip": clip_folder(root / "clip", seed=2),
            "midas": dpt_folder(root / "midas", seed=3)}
    return {k: str(root / k) for k in refs}, refs


@pytest.fixture(scope="session")
def tiny_models(tiny_folders):
    """``tiny_folders`` loaded by sculptjax: {name: model}."""
    from sculptjax.models import load_clip_vision, load_dino, load_midas

    paths, _ = tiny_folders
    return {"dino": load_dino(paths["dino"]), "clip": load_clip_vision(paths["clip"]),
            "midas": load_midas(paths["midas"])}
