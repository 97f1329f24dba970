"""sculptjax's XLA:CPU flags: set on import, never over the user's own, and really in effect."""

import json
import os
import subprocess
import sys

import pytest

from sculptjax import _xla_flags
from sculptjax._xla_flags import CPU_FLAGS, apply_cpu_flags


def test_flags_added_once_and_user_flags_win(monkeypatch):
    monkeypatch.setattr(_xla_flags, "_jaxlib_version", lambda: "0.10.2")
    env = {"XLA_FLAGS": "--xla_cpu_experimental_xnn_fusion_type=dot --xla_foo=1"}
    out = apply_cpu_flags(env)
    assert "--xla_cpu_experimental_xnn_fusion_type=dot" in out.split()
    assert out.count("xnn_fusion_type") == 1
    assert f"--xla_cpu_experimental_ynn_fusion_type={CPU_FLAGS['--xla_cpu_experimental_ynn_fusion_type']}" in out
    assert apply_cpu_flags(env) == out  # idempotent
    assert apply_cpu_flags({"SCULPTJAX_XLA_FLAGS": "0"}) == ""


def test_untested_jaxlib_gets_no_flags(monkeypatch):
    monkeypatch.setattr(_xla_flags, "_jaxlib_version", lambda: "9.0.0")
    env = {}
    assert apply_cpu_flags(env) == "" and "XLA_FLAGS" not in env


only_tested_jaxlib = pytest.mark.skipif(not _xla_flags._jaxlib_version().startswith(_xla_flags.TESTED_JAXLIB),
                                        reason="flags only set on tested jaxlib releases")


# Both checks run in one fresh process per setting (each start imports JAX): the convolution's
# compiled HLO, then the scheduler check's temporary buffer size, as one JSON line.
_PROBE = ("import json, sculptjax, jax, jax.numpy as jnp\n"
          # importing sculptjax before any computation changes the compiled kernels
          "conv = jax.jit(lambda x, w: jax.lax.conv_general_dilated(x, w, (1, 1), 'SAME',"
          " dimension_numbers=('NHWC', 'HWIO', 'NHWC')))\n"
          "hlo = conv.lower(jnp.ones((1, 32, 32, 64)), jnp.ones((3, 3, 64, 64))).compile().as_text()\n"
          # a chain whose independent branches the concurrency-optimised scheduler runs side by side
          "def f(x):\n"
          "    ys = [jnp.sin(x * (i + 1)) @ x for i in range(8)]\n"
          "    out = ys[0]\n"
          "    for y in ys[1:]:\n"
          "        out = jnp.tanh(out @ x) + y\n"
          "    return out\n"
          "temp = jax.jit(f).lower(jnp.ones((256, 256))).compile().memory_analysis().temp_size_in_bytes\n"
          "print(json.dumps({'conv_hlo': hlo, 'temp_bytes': int(temp)}))\n")


@pytest.fixture(scope="module")
def probe_on_off():
    """The probe's results in fresh processes: sculptjax's flags on, then off (SCULPTJAX_XLA_FLAGS=0);
    computed once, both flag tests read them."""
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "SCULPTJAX_XLA_FLAGS")}

    def run(e):
        out = subprocess.run([sys.executable, "-c", _PROBE], env=e, capture_output=True, text=True,
                             check=True).stdout
        return json.loads(out.strip().splitlines()[-1])
    return run(env), run(dict(env, SCULPTJAX_XLA_FLAGS="0"))


@only_tested_jaxlib
def test_import_takes_convolutions_off_ynnpack(probe_on_off):
    on, off = (r["conv_hlo"] for r in probe_on_off)
    # XLA's default wraps this convolution in a YNNPACK fusion; with the flags it stays a plain
    # convolution instruction (which library then runs it does not show in the HLO)
    assert "__ynn_fusion" in off
    assert "__ynn_fusion" not in on and "convolution(" in on


@only_tested_jaxlib
def test_import_selects_the_memory_optimised_scheduler(probe_on_off):
    # with the memory-optimised scheduler XLA needs a smaller temporary buffer for the chain
    on, off = (r["temp_bytes"] for r in probe_on_off)
    assert on < off, (on, off)
