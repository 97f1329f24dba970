"""The example of docs/deform.md ("Edit specs as functions of their numbers") runs as printed: its
gradient of an image loss reaches the spec's numbers, and its vmapped rotation sweep is the
edit at each angle (the gradients' values are checked against finite differences in
``test_edit_fn.py``)."""

import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import trimesh

from sculptjax.core import Mesh, Skeleton

DOC = Path(__file__).resolve().parents[2] / "docs" / "deform.md"


def _example() -> str:
    text = DOC.read_text()
    section = text.split("## Edit specs as functions of their numbers", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    assert len(blocks) == 1, "the section has one python example"
    return blocks[0]


def _arm():
    """A bar along x, 0.8 long, with a shoulder and an elbow halfway."""
    tm = trimesh.creation.box(extents=(0.8, 0.15, 0.15))
    v, f = trimesh.remesh.subdivide(tm.vertices, tm.faces)
    v, f = trimesh.remesh.subdivide(v, f)
    mesh = Mesh.create(v, f, vertex_colors=np.clip(0.5 + v, 0, 1))
    skeleton = Skeleton.create(["left_shoulder", "left_elbow", "left_hand"], [-1, 0, 1],
                               positions=[[-0.4, 0, 0], [0, 0, 0], [0.4, 0, 0]])
    return mesh, skeleton


def test_the_deform_doc_example_runs():
    mesh, skeleton = _arm()
    ns = {"mesh": mesh, "skeleton": skeleton, "target": jnp.full((64, 64, 3), 0.5, jnp.float32)}
    exec(compile(_example(), str(DOC), "exec"), ns)
    grads, edit, with_angle = ns["grads"], ns["edit"], ns["with_angle"]
    g_pose, g_rot = np.asarray(grads[0]["rotate_deg"]), np.asarray(grads[1]["degrees"])
    assert g_pose.shape == (3,) and g_rot.shape == ()
    assert np.all(np.isfinite(g_pose)) and np.abs(g_pose).max() > 0 and abs(float(g_rot)) > 0
    vertices, angles = ns["vertices"], ns["angles"]
    assert vertices.shape == (8, mesh.num_vertices, 3)
    for i in (0, 7):
        np.testing.assert_allclose(np.asarray(vertices[i]), np.asarray(edit(with_angle(angles[i])).vertices),
                                   atol=1e-5)
    assert np.abs(np.asarray(vertices[7] - vertices[0])).max() > 0.1
