"""Chamfer distance: zero for a mesh against itself, the radius gap for concentric spheres."""

import numpy as np
import trimesh

from sculptjax.geometry import chamfer_distance


def test_chamfer_of_a_mesh_with_itself_is_zero_and_of_concentric_spheres_is_the_gap():
    s = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    v, f = np.asarray(s.vertices), np.asarray(s.faces)
    same = chamfer_distance(v, f, v, f, num_samples=2000)
    assert same.a_to_b < 1e-9 and same.b_to_a < 1e-9
    # A inside B: every point of A is 0.5 from B's surface, up to the faceting of the sphere
    d = chamfer_distance(v, f, 1.5 * v, f, num_samples=2000)
    assert abs(d.a_to_b - 0.5) < 0.02 and abs(d.b_to_a - 0.5) < 0.02
    assert d.symmetric == 0.5 * (d.a_to_b + d.b_to_a)
