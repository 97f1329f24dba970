"""The device mesh and shardings: padding rules and device selection on one device here, and the
three sharded stages on 4 forced host devices (one subprocess, ``multi_device_checks.py``).

The 4-device subprocess compiles six programs (each stage on one device and split): it runs in
`make test-slow`, once under XLA:CPU's cheap optimisation pipeline and once under the default one;
each check compares the split program with the one-device program compiled alike. Its fast twin
in `make test` runs the smallest stage, the guided NeRF steps, on 2 forced host devices under the
cheap pipeline: the same sharding helpers (mesh, replicated parameters, a batch split over the
data axis) against one device."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sculptjax.errors import ConfigError
from sculptjax.sharding import (DATA_AXIS, batch_sharding, device_count, make_mesh, pad_batch, padded_size,
                                replicated, select_devices, unpad_batch)
from tests.conftest import CHEAP_XLA_FLAGS

pytestmark = pytest.mark.heavy  # collected first (tests/conftest.py): the 4-device subprocess is long


def test_pad_and_drop_round_trip():
    mesh = make_mesh(1)
    assert mesh.axis_names == (DATA_AXIS,) and device_count(mesh) == 1 and padded_size(5, mesh) == 5
    tree = {"a": jnp.arange(6.0), "b": jnp.arange(12.0).reshape(6, 2)}
    padded = pad_batch(tree, 8)
    assert padded["a"].shape == (8,) and padded["b"].shape == (8, 2)
    np.testing.assert_array_equal(np.asarray(padded["b"][6:]), np.repeat(np.asarray(tree["b"][-1:]), 2, 0))
    back = unpad_batch(padded, 6)
    for k in tree:
        np.testing.assert_array_equal(np.asarray(back[k]), np.asarray(tree[k]))


def test_pad_batch_refuses_what_it_cannot_pad():
    from sculptjax.errors import InputError

    for tree, n, want in (({"a": jnp.zeros((0, 2))}, 4, "empty"), ([], 4, "empty"),
                          ({"a": jnp.zeros((5,))}, 4, "larger than the padded size 4"),
                          ({"a": jnp.zeros((2,)), "b": jnp.zeros((3,))}, 4, r"differ \(\[2, 3\]\)"),
                          ({"a": jnp.zeros((2,)), "s": jnp.float32(1)}, 4, "scalar")):
        with pytest.raises(InputError, match=want):
            pad_batch(tree, n)
    one = pad_batch({"a": jnp.arange(3.0)}, 3)  # already the padded size: unchanged
    np.testing.assert_array_equal(np.asarray(one["a"]), [0.0, 1.0, 2.0])


def test_device_selection_and_errors():
    n = len(jax.local_devices())
    assert select_devices(None) == jax.local_devices() == select_devices(0)
    assert select_devices(1) == jax.local_devices()[:1]
    mesh = make_mesh(1)
    assert make_mesh(mesh) is mesh and select_devices(mesh) == list(mesh.devices.flat)
    assert replicated(mesh).is_fully_replicated
    assert batch_sharding(mesh).spec == jax.sharding.PartitionSpec(DATA_AXIS)
    with pytest.raises(ConfigError, match=f"has {n} local"):
        make_mesh(n + 1)
    with pytest.raises(ConfigError, match="empty"):
        make_mesh([])
    with pytest.raises(ConfigError, match="one axis"):
        make_mesh(jax.sharding.Mesh(np.array(jax.local_devices()[:1]).reshape(1, 1), ("x", "y")))


def test_cli_rejects_more_devices_than_present(tmp_path, capsys):
    # in-process: the check runs in the command before any model is loaded
    from PIL import Image

    from sculptjax.cli import main

    n = len(jax.local_devices())
    img = tmp_path / "p.png"
    Image.fromarray(np.zeros((64, 64, 3), np.uint8)).save(img)
    capsys.readouterr()
    rc = main(["enhance", "--input", str(img), "--coarse", str(img), "--depth", str(img), "--mask", str(img),
               "--class", "dog", "--devices", str(n + 3), "--out", str(tmp_path / "out")])
    stderr = capsys.readouterr().err
    assert rc == 2 and f"devices={n + 3}" in stderr and "Traceback" not in stderr, stderr
    assert not (tmp_path / "out").exists()


def _multi_device_checks(devices: int, xla_flags: str, *checks: str) -> dict:
    """The measurements of ``multi_device_checks.py`` (``checks``: all when none) on ``devices``
    forced host devices, under the XLA pipeline of ``xla_flags``."""
    flags = f"--xla_force_host_platform_device_count={devices} {xla_flags}".strip()
    env = dict(os.environ, XLA_FLAGS=flags, HF_HUB_OFFLINE="1",
               PYTHONPATH=os.pathsep.join([str(Path(__file__).parents[1])] + sys.path))
    r = subprocess.run([sys.executable, str(Path(__file__).with_name("multi_device_checks.py")), *checks], env=env,
                       capture_output=True, text=True, timeout=3600)
    assert r.returncode == 0, r.stderr[-4000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module", params=[pytest.param(CHEAP_XLA_FLAGS, id="cheap-xla", marks=pytest.mark.slow),
                                        pytest.param("", id="default-xla", marks=pytest.mark.slow)])
def four_devices(request):
    """The measurements of every check on 4 forced host devices, under the parameter's pipeline."""
    return _multi_device_checks(4, request.param)


def _assert_nerf_steps_equal(m):
    assert m["nerf_steps"] == 20 and m["nerf_loss_falls"]
    assert m["nerf_loss_rel"] <= 1e-4, m


def test_enhancement_grid_on_four_devices_equals_one(four_devices):
    m = four_devices
    assert m["devices"] == 4 and m["grid_images"] == [6, 32, 32, 3]
    assert m["grid_latent_rel"] <= 1e-5, m  # the sharded program's output
    assert m["grid_image_abs"] <= 1e-4, m  # after the VAE decoder, which amplifies rounding
    assert m["grid_knobs_matter"] > 1e-3  # the comparison is between different images per setting
    assert m["grid_inputs_split"] and m["params_replicated"] and m["output_split"] and m["result_split"]
    assert m["result_sharding_devices"] == 4


def test_dreambooth_step_on_four_devices_equals_one(four_devices):
    m = four_devices
    assert m["dreambooth_loss_rel"] <= 1e-5, m
    assert m["dreambooth_weights_abs"] <= 1e-6, m
    assert m["dreambooth_moved"] > 1e-4  # the step changed the adapters


def test_nerf_steps_on_two_devices_equal_one(four_devices):
    _assert_nerf_steps_equal(four_devices)


def test_nerf_steps_on_two_of_two_forced_devices_equal_one():
    """The fast twin of the 4-device checks: a process with 2 host devices, the NeRF stage split."""
    m = _multi_device_checks(2, CHEAP_XLA_FLAGS, "nerf_steps")
    assert m["devices"] == 2
    _assert_nerf_steps_equal(m)
