"""The ``default_xla`` tests of a cheap run (`make test`, ``SCULPTJAX_TEST_XLA=cheap``), run in one
subprocess under XLA:CPU's default compile pipeline (tests/conftest.py leaves them out of the cheap
run): checks whose outcome depends on that pipeline's rounding (programs agreeing bit for bit),
and tests whose run outweighs their compile (the cheap pipeline's code runs them slower)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import CHEAP_XLA_FLAGS, DEFAULT_XLA_TESTS, NO_FUSION_EMITTERS, TEST_XLA

pytestmark = pytest.mark.heavy  # its subprocess runs a share of the suite: collected first

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(TEST_XLA != "cheap", reason="a default-pipeline run runs the default_xla tests in place")
def test_default_xla_tests_pass_under_the_default_pipeline(request):
    ids = request.config.stash.get(DEFAULT_XLA_TESTS, [])
    if not ids:
        pytest.skip("no default_xla test is in this run")
    # the default optimisation level, with the classic fusion code generation of the cheap run kept:
    # it compiles in about a third less time, and these checks pass under it as under the default
    cheap_only = set(CHEAP_XLA_FLAGS.split()) - {NO_FUSION_EMITTERS}
    flags = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split() if f not in cheap_only)
    env = dict(os.environ, SCULPTJAX_TEST_XLA="default", XLA_FLAGS=flags)
    env.pop("PYTEST_XDIST_WORKER", None)
    env.pop("PYTEST_ADDOPTS", None)  # e.g. xdist's -n, which this one-process run does not take
    if "SCULPTJAX_TEST_PROFILE" in env:  # the subprocess's own file beside this worker's
        env["SCULPTJAX_TEST_PROFILE"] += f".default-{os.environ.get('PYTEST_XDIST_WORKER', 'main')}"
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:xdist", "-p", "no:cacheprovider",
                        "-o", "addopts=", *ids], cwd=ROOT, env=env, capture_output=True, text=True, timeout=3000)
    assert r.returncode == 0, r.stdout[-6000:] + r.stderr[-2000:]
    assert f"{len(ids)} passed" in r.stdout, r.stdout[-3000:]
