"""Automatic rigging (deform.rig): joints inside, one joint per limb end, template labels, a pose
edit on an auto-rigged mesh, the CLI and its errors.

Meshes nobody tuned the rig for: the demo creature, a trimesh capsule and a four-legged animal
built here from fused spheres and capsules.
"""

from __future__ import annotations

import json
import re

import igl
import manifold3d as m3d
import numpy as np
import pytest
import trimesh

from sculptjax.cli import main
from sculptjax.core import Mesh, Skeleton
from sculptjax.deform import apply_edits, auto_rig, parse_edit_spec
from sculptjax.demo.asset import build_demo_asset
from sculptjax.errors import InputError
from sculptjax.io.meshes import save_mesh


def _sphere(c, r):
    return m3d.Manifold.sphere(r, 24).translate(tuple(float(x) for x in c))


def _capsule(a, b, r):
    return m3d.Manifold.batch_hull([_sphere(a, r), _sphere(b, r)])


LEG_XY = [(x, y) for x in (0.28, -0.28) for y in (0.1, -0.1)]  # front-left, front-right, hind-left, hind-right
QUAD_TIPS = {"head": (0.62, 0.0, 0.55), "tail": (-0.8, 0.0, 0.55),
             **{f"foot{k}": (x + 0.02, y, -0.1) for k, (x, y) in enumerate(LEG_XY)}}


def _quadruped() -> Mesh:
    """Body along +x (head forward at +x, tail at -x), four legs, neck, head, thin tail."""
    parts = [_capsule((-0.3, 0, 0.35), (0.3, 0, 0.35), 0.15), _sphere(QUAD_TIPS["head"], 0.12),
             _capsule((0.3, 0, 0.4), (0.58, 0, 0.52), 0.08), _capsule((-0.35, 0, 0.38), QUAD_TIPS["tail"], 0.035)]
    parts += [_capsule((x, y, 0.3), (x + 0.02, y, -0.1), 0.05) for x, y in LEG_XY]
    m = m3d.Manifold.batch_boolean(parts, m3d.OpType.Add).to_mesh()
    return Mesh.create(np.asarray(m.vert_properties)[:, :3], np.asarray(m.tri_verts))


@pytest.fixture(scope="module")
def demo():
    return build_demo_asset(texture_size=32, background_size=16)


@pytest.fixture(scope="module")
def meshes(demo):
    cap = trimesh.creation.capsule(height=1.6, radius=0.3, count=[16, 16])
    return {"demo": demo.mesh, "capsule": Mesh.create(cap.vertices, cap.faces), "quadruped": _quadruped()}


@pytest.fixture(scope="module")
def rigs(meshes):
    return {(name, tpl): auto_rig(meshes[name], tpl)
            for name, tpl in [("demo", None), ("demo", "humanoid"), ("capsule", None),
                              ("quadruped", None), ("quadruped", "quadruped")]}


def _demo_tips(demo):
    p = {n: np.asarray(x) for n, x in zip(demo.skeleton.names, np.asarray(demo.skeleton.positions))}
    tips = {"head": p["head"] + (0, 0, 0.05)}
    for s in ("left", "right"):
        tips[f"{s}_hand"] = p[f"{s}_wrist"] + (0, 0, -0.02)
        tips[f"{s}_foot"] = p[f"{s}_ankle"] + (0.05, 0, -0.03)
    return tips


def _limb_ends(sk: Skeleton) -> np.ndarray:
    """Positions of the joints with one bone (leaves of the undirected joint tree)."""
    degree = np.zeros(sk.num_joints, int)
    for j, p in enumerate(sk.parents):
        if p >= 0:
            degree[j] += 1
            degree[p] += 1
    return np.asarray(sk.positions)[degree == 1]


@pytest.mark.parametrize("key", [("demo", None), ("demo", "humanoid"), ("capsule", None),
                                 ("quadruped", None), ("quadruped", "quadruped")])
def test_every_joint_inside(rigs, meshes, key):
    mesh, sk = meshes[key[0]], rigs[key]
    w = igl.winding_number(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64),
                           np.asarray(sk.positions, np.float64))
    assert sk.num_joints >= 2
    assert np.all(w > 0.5), dict(zip(sk.names, np.round(w, 3)))


@pytest.mark.parametrize("key", [("demo", None), ("demo", "humanoid"), ("capsule", None),
                                 ("quadruped", None), ("quadruped", "quadruped")])
def test_one_joint_per_limb_end(rigs, demo, key):
    tips = {"demo": _demo_tips(demo), "quadruped": QUAD_TIPS,
            "capsule": {"top": (0, 0, 0.8), "bottom": (0, 0, -0.8)}}[key[0]]
    ends = _limb_ends(rigs[key])
    t = np.asarray(list(tips.values()), np.float64)
    d = np.linalg.norm(ends[:, None] - t[None], axis=-1)  # ends x tips
    assert len(ends) == len(tips)
    near = d < 0.15
    assert np.all(near.sum(0) == 1), (tips.keys(), np.round(ends, 3))  # each tip: exactly one end joint
    assert np.all(near.sum(1) == 1)


def test_generic_names_and_root(rigs, meshes):
    for (name, tpl), sk in rigs.items():
        if tpl is not None:
            continue
        assert sk.names[0] == "root" and sk.parents[0] == -1
        assert all(re.fullmatch(r"branch\d+_joint\d+", n) for n in sk.names[1:])
        m = meshes[name]
        centre = trimesh.Trimesh(np.asarray(m.vertices), np.asarray(m.faces), process=False).center_mass
        d = np.linalg.norm(np.asarray(sk.positions) - centre, axis=1)
        assert d[0] <= d.min() + 0.02  # the root is the joint nearest the volume centroid (to a voxel)
    cap = rigs[("capsule", None)]
    assert cap.num_joints == 3 and abs(float(cap.positions[0, 2])) < 0.1  # split in the middle


def _mirror(name):
    return name.replace("left", "@").replace("right", "left").replace("@", "right")


def test_humanoid_labels_match_demo_skeleton(rigs, demo):
    sk = rigs[("demo", "humanoid")]
    ref = {n: np.asarray(p) for n, p in zip(demo.skeleton.names, np.asarray(demo.skeleton.positions))}
    pos = {n: np.asarray(p) for n, p in zip(sk.names, np.asarray(sk.positions))}
    assert set(ref) <= set(pos) and sk.names[0] == "pelvis"
    ref_names = list(ref)
    ref_pos = np.stack([ref[n] for n in ref_names])
    for n in ("head", "left_wrist", "right_wrist", "left_ankle", "right_ankle", "left_elbow", "right_elbow"):
        assert ref_names[int(np.argmin(np.linalg.norm(ref_pos - pos[n], axis=1)))] == n
    for n in ref:
        if "left" in n or "right" in n:  # left is left: nearer its own side than the mirror joint
            assert np.linalg.norm(pos[n] - ref[n]) < np.linalg.norm(pos[n] - ref[_mirror(n)]), n
            assert np.sign(pos[n][1]) == (1 if n.startswith("left") else -1), n
    # parents follow the demo creature's
    for n in ref:
        p_ref = demo.skeleton.parents[demo.skeleton.index(n)]
        p_sk = sk.parents[sk.index(n)]
        assert (p_ref < 0 and p_sk < 0) or demo.skeleton.names[p_ref] == sk.names[p_sk], n


def test_quadruped_template(rigs):
    sk = rigs[("quadruped", "quadruped")]
    pos = {n: np.asarray(p) for n, p in zip(sk.names, np.asarray(sk.positions))}
    assert np.linalg.norm(pos["head"] - QUAD_TIPS["head"]) < 0.1
    assert np.linalg.norm(pos["tail_tip"] - QUAD_TIPS["tail"]) < 0.1
    # front legs carry the arm names; left is +y for an animal facing +x
    ends = {"left_wrist": LEG_XY[0], "right_wrist": LEG_XY[1], "left_ankle": LEG_XY[2], "right_ankle": LEG_XY[3]}
    for n, (x, y) in ends.items():
        assert np.linalg.norm(pos[n][:2] - (x, y)) < 0.06, (n, pos[n])
    for n in ("elbow", "knee"):
        for s in ("left", "right"):
            name = f"{s}_{n}"
            assert 0.0 < pos[name][2] < 0.25 and np.sign(pos[name][1]) == (1 if s == "left" else -1)


def test_pose_edit_on_auto_rigged_demo(rigs, demo):
    sk = rigs[("demo", "humanoid")]
    spec = parse_edit_spec("edits:\n  - {op: pose, joint: left_shoulder, rotate_deg: [70, 0, 0]}\n"
                           "  - {op: pose, joint: left_elbow, rotate_deg: [45, 0, 0]}\n")
    out = apply_edits(spec, demo.mesh, skeleton=sk)
    v0 = np.asarray(demo.mesh.vertices)
    d = np.linalg.norm(np.asarray(out.objects[0].mesh.vertices) - v0, axis=1)
    ref = np.asarray(demo.skeleton.positions)
    hand = np.linalg.norm(v0 - ref[demo.skeleton.index("left_wrist")], axis=1) < 0.06
    other_hand = np.linalg.norm(v0 - ref[demo.skeleton.index("right_wrist")], axis=1) < 0.06
    feet = v0[:, 2] < -0.45
    assert hand.sum() > 20 and other_hand.sum() > 20 and feet.sum() > 20
    assert float(d[other_hand].max()) < 1e-4  # left is left: the right arm stays
    assert d[hand].min() > 0.2          # the raised hand moves (arm length ~0.3 about the shoulder)
    assert float(d[feet].max()) < 1e-4  # the feet stay
    new_hand_z = np.asarray(out.objects[0].mesh.vertices)[hand, 2].mean()
    assert new_hand_z > v0[hand, 2].mean() + 0.2  # raised, not lowered


def test_extracted_isosurface_of_the_demo_creature(demo):
    """A marching-cubes mesh like the one reconstruction and extraction write: same labels."""
    from sculptjax.extract import IsosurfaceOptions, extract_isosurface, voxelize

    iso = extract_isosurface(voxelize(demo.mesh, resolution=64), IsosurfaceOptions(resolution=64)).mesh
    sk = auto_rig(iso, "humanoid")
    w = igl.winding_number(np.asarray(iso.vertices, np.float64), np.asarray(iso.faces, np.int64),
                           np.asarray(sk.positions, np.float64))
    assert np.all(w > 0.5)
    ref = np.asarray(demo.skeleton.positions)
    for n in demo.skeleton.names:
        nearest = demo.skeleton.names[int(np.argmin(np.linalg.norm(ref - np.asarray(sk.positions[sk.index(n)]), axis=1)))]
        assert nearest == n or n in ("pelvis", "spine", "chest", "neck"), (n, nearest)


def test_skeleton_json_round_trip(rigs):
    sk = rigs[("quadruped", "quadruped")]
    back = Skeleton.from_dict(json.loads(json.dumps(sk.to_dict())))
    assert back.names == sk.names and back.parents == sk.parents
    np.testing.assert_array_equal(np.asarray(back.rest_transforms), np.asarray(sk.rest_transforms))


def test_cavity_is_filled(meshes, rigs):
    """A hollow pocket inside (as a reconstruction may have) leaves the curve skeleton as it was."""
    cap = meshes["capsule"]
    pocket = trimesh.creation.icosphere(2, radius=0.12)
    v = np.concatenate([np.asarray(cap.vertices), pocket.vertices])
    f = np.concatenate([np.asarray(cap.faces), pocket.faces[:, ::-1] + len(cap.vertices)])  # inward-facing
    sk = auto_rig(Mesh.create(v, f))
    plain = rigs[("capsule", None)]
    assert sk.num_joints == plain.num_joints
    np.testing.assert_allclose(np.sort(np.asarray(sk.positions)[:, 2]), np.sort(np.asarray(plain.positions)[:, 2]),
                               atol=0.05)


def test_small_hole_takes_the_winding_number():
    s = trimesh.creation.icosphere(3, radius=0.5)
    mesh = Mesh.create(s.vertices, s.faces[3:])  # three faces missing: open
    sk = auto_rig(mesh, voxel_resolution=32)
    w = igl.winding_number(np.asarray(s.vertices), np.asarray(s.faces, np.int64), np.asarray(sk.positions, np.float64))
    assert np.all(w > 0.5)


def test_errors(meshes):
    with pytest.raises(InputError, match="without faces"):
        auto_rig(Mesh.create(np.zeros((3, 3)) + np.eye(3), np.zeros((0, 3), np.int32)))
    square = Mesh.create([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]])
    with pytest.raises(InputError, match="encloses"):
        auto_rig(square)
    with pytest.raises(InputError, match="unknown rig template 'dog'"):
        auto_rig(meshes["capsule"], "dog")
    with pytest.raises(InputError, match="limb tips"):
        auto_rig(meshes["capsule"], "humanoid")
    with pytest.raises(InputError, match="voxel_resolution"):
        auto_rig(meshes["capsule"], voxel_resolution=4)


def test_cli(tmp_path, meshes, capsys):
    mp = save_mesh(meshes["quadruped"], tmp_path / "animal.obj")
    out = tmp_path / "animal_skeleton.json"
    assert main(["rig", str(mp), "--out", str(out), "--template", "quadruped", "--voxel-resolution", "64"]) == 0
    sk = Skeleton.from_dict(json.loads(out.read_text()))
    assert "left_wrist" in sk.names and "tail_tip" in sk.names
    capsys.readouterr()
    assert main(["rig", str(tmp_path / "missing.obj"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("sculptjax rig: error:") and "does not exist" in err and "\n" not in err
    # a failing rig leaves no file behind
    bad = tmp_path / "bad.json"
    sq = tmp_path / "square.obj"
    sq.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\nf 1 3 4\n")
    assert main(["rig", str(sq), "--out", str(bad)]) == 2
    assert not bad.exists() and not list(tmp_path.glob(".bad*"))
    with pytest.raises(SystemExit) as e:
        main(["rig", str(mp), "--out", str(out), "--template", "dog"])
    assert e.value.code == 2


def _branch(k: int, rng) -> "Branch":
    from sculptjax.deform.rig.skeleton_graph import Branch

    pts = np.cumsum(rng.normal(size=(k, 3)), axis=0)
    return Branch(0, 1, pts, rng.uniform(0.1, 2.0, k))


@pytest.mark.parametrize("k", [1, 2, 3, 4, 7])
def test_limb_joints_are_distinct_on_short_limbs(k):
    """Every template limb of 1-3 joints on a path of k points gets distinct joint positions."""
    from sculptjax.deform.rig.templates import limb_joint_indices, resample_branch

    rng = np.random.default_rng(k)
    for count in (1, 2, 3):
        for bend_tol in (0.0, 0.5, 1e9):
            br = _branch(k, rng)
            if k < count:
                with pytest.raises(InputError, match="distinct joints"):
                    limb_joint_indices(br, count, bend_tol)
                if k == 1:  # a path of one point has no length to share
                    with pytest.raises(InputError, match="zero length"):
                        resample_branch(br, count)
                    continue
                br = resample_branch(br, count)
            idx = limb_joint_indices(br, count, bend_tol)
            assert len(idx) == count and idx[-1] == len(br.points) - 1, (k, count, idx)
            assert all(a < b for a, b in zip(idx[:-1], idx[1:])), (k, count, idx)
            p = br.points[idx]
            assert len(np.unique(p, axis=0)) == count


def test_resampled_limb_keeps_its_path_and_a_point_limb_is_refused():
    from sculptjax.deform.rig.skeleton_graph import Branch
    from sculptjax.deform.rig.templates import resample_branch

    br = Branch(3, 5, np.array([[0.0, 0, 0], [1, 0, 0], [1, 2, 0]]), np.array([1.0, 2.0, 4.0]))
    r = resample_branch(br, 4)  # path length 3: points at arc length 0, 1, 2, 3
    np.testing.assert_allclose(r.points, [[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 2, 0]], atol=1e-12)
    np.testing.assert_allclose(r.radii, [1, 2, 3, 4])
    assert (r.a, r.b) == (3, 5) and r.length == pytest.approx(br.length)
    with pytest.raises(InputError, match="zero length"):
        resample_branch(Branch(0, 1, np.zeros((1, 3)), np.ones(1)), 2)


def test_joints_moved_inside_do_not_land_on_another_joint():
    from sculptjax.deform.rig.auto_rig import move_joints_inside

    sk_pts = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
    pos = np.array([[0.0, 0, 0], [0.1, 1, 0], [0.2, 1, 0], [3, 0, 0]])  # 1 and 2 outside, nearest to point 0
    out = move_joints_inside(pos, np.array([False, True, True, False]), sk_pts, min_gap=0.5)
    np.testing.assert_array_equal(out[[0, 3]], pos[[0, 3]])
    assert all(any(np.allclose(p, q) for q in sk_pts) for p in out[1:3])
    d = np.linalg.norm(out[:, None] - out[None], axis=-1) + np.eye(4) * 9
    assert d.min() >= 0.5, out
    np.testing.assert_array_equal(out[1], sk_pts[1])  # the nearest free point, in joint order
    np.testing.assert_array_equal(out[2], sk_pts[2])


def test_cli_refuses_a_folder_and_an_overflowing_mesh(tmp_path, capsys):
    (tmp_path / "m.obj").mkdir()
    big = tmp_path / "big.obj"
    big.write_text("v 0 0 0\nv 1e39 0 0\nv 0 1e39 0\nv 0 0 1e39\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    for mesh, want in ((tmp_path / "m.obj", "is a folder"), (big, "float32")):
        capsys.readouterr()
        assert main(["rig", str(mesh), "--out", str(tmp_path / "s.json")]) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and want in err and "zero area" not in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.obj", "m.obj"]
