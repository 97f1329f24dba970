"""Automatic rigging: a closed mesh -> a Skeleton from its curve skeleton (voxel thinning).

voxelize the inside (``voxel_skeleton``) -> thin to curves -> tree, spurs pruned, close
junctions merged (``skeleton_graph``) -> joints at ends, branch points, bends and splits of
long bones, rooted at the joint nearest the centroid, with generic names (``joints``), or the
limbs matched to a template and the joints named after it (``templates``). Every joint is
checked to lie inside the mesh (winding number > 1/2) and moved to the nearest skeleton voxel
if not. Rest transforms have identity axes, like the demo creature's skeleton, so a pose
edit's Euler angles turn about world axes at the joint.
"""

from __future__ import annotations

from typing import Dict, List, Optional

import networkx as nx
import numpy as np
from jaxtyping import Bool, Float

from sculptjax.core.mesh import Mesh
from sculptjax.core.skeleton import Skeleton
from sculptjax.deform.rig.joints import branch_joint_indices, generic_joint_tree, generic_names, root_tree
from sculptjax.deform.rig.skeleton_graph import BranchGraph, branch_graph, prune_spurs, trim_tips, voxel_tree
from sculptjax.deform.rig.templates import TEMPLATES, limb_joint_indices, match_limbs, resample_branch
from sculptjax.deform.rig.voxel_skeleton import skeleton_voxels, voxel_interior, winding_numbers
from sculptjax.errors import InputError

__all__ = ["auto_rig", "move_joints_inside", "RIG_TEMPLATES"]

RIG_TEMPLATES = tuple(TEMPLATES)


def _hub_path_points(graph: BranchGraph, a: int, b: int) -> np.ndarray:
    """The skeleton polyline (K, 3) between key nodes a and b."""
    g = nx.Graph()
    for i, br in enumerate(graph.branches):
        g.add_edge(br.a, br.b, index=i)
    nodes = nx.shortest_path(g, a, b) if a != b else [a]
    pts = [graph.positions[a][None]]
    for u, v in zip(nodes[:-1], nodes[1:]):
        pts.append(graph.branches[g[u][v]["index"]].oriented(u).points)
    return np.concatenate(pts)


def _template_skeleton(name: str, graph: BranchGraph, inside_pts: np.ndarray, body_radius: float, *,
                       bend_ratio: float, max_bone_ratio: float, voxel: float):
    """(names, parents, positions) of the template's joints plus the unmatched limbs' joints."""
    tpl = TEMPLATES[name]
    roles, extras = match_limbs(tpl, graph, inside_pts, body_radius)
    pos: Dict[str, np.ndarray] = {}
    parent: Dict[str, str] = {}
    chains: List[List[str]] = []
    starts: Dict[str, List[np.ndarray]] = {"pelvis": [], "chest": []}
    hub_nodes: Dict[str, List[int]] = {"pelvis": [], "chest": []}
    for limb in tpl.limbs:
        br = roles.get(limb.role)
        if br is None:
            continue
        if len(br.points) < len(limb.names):
            br = resample_branch(br, len(limb.names))
        idx = limb_joint_indices(br, len(limb.names), bend_ratio * float(np.mean(br.radii)))
        for k, (n, i) in enumerate(zip(limb.names, idx)):
            pos[n] = br.points[i]
            parent[n] = limb.hub if k == 0 else limb.names[k - 1]
        chains.append(list(limb.names))
        if limb.role.endswith(("_arm", "_leg")):
            starts[limb.hub].append(pos[limb.names[0]])
            hub_nodes[limb.hub].append(br.a)
    pos["pelvis"] = np.mean(starts["pelvis"], axis=0)
    pos["chest"] = np.mean(starts["chest"], axis=0)
    path = _hub_path_points(graph, hub_nodes["pelvis"][0], hub_nodes["chest"][0])
    mid = 0.5 * (pos["pelvis"] + pos["chest"])
    pos["spine"] = path[int(np.argmin(np.linalg.norm(path - mid, axis=1)))]
    names = ["pelvis", "spine", "chest"] + [n for c in chains for n in c]
    parent.update({"spine": "pelvis", "chest": "spine"})
    # unmatched limbs hang from the nearest template joint, with generic names
    for k, br in enumerate(extras, start=1):
        anchor = min(names, key=lambda n: float(np.linalg.norm(pos[n] - br.points[0])))
        idx = branch_joint_indices(br, bend_ratio=bend_ratio, max_bone_ratio=max_bone_ratio, voxel=voxel)
        prev = anchor
        for i, pi in enumerate(idx[1:], start=1):
            n = f"branch{k}_joint{i}"
            pos[n], parent[n] = br.points[pi], prev
            names.append(n)
            prev = n
    parents = [-1 if n == "pelvis" else names.index(parent[n]) for n in names]
    return names, parents, np.asarray([pos[n] for n in names])


def _generic_skeleton(graph: BranchGraph, centroid: np.ndarray, *, bend_ratio: float,
                      max_bone_ratio: float, voxel: float):
    pos, bones = generic_joint_tree(graph, bend_ratio=bend_ratio, max_bone_ratio=max_bone_ratio, voxel=voxel)
    root = int(np.argmin(np.linalg.norm(pos - centroid, axis=1)))
    order, parents = root_tree(len(pos), bones, root)
    return generic_names(parents), parents, pos[order]


def move_joints_inside(positions: Float[np.ndarray, "J 3"], outside: Bool[np.ndarray, "J"],
                       skeleton_points: Float[np.ndarray, "N 3"], min_gap: float) -> np.ndarray:
    """Each joint marked ``outside`` moved to the nearest skeleton point at least ``min_gap`` from
    every other joint (the nearest of all when none is that far), so no two joints coincide."""
    pos = np.array(positions, np.float64)
    for j in np.nonzero(outside)[0]:  # only averaged joints (pelvis, chest) can land outside
        others = np.delete(pos, j, axis=0)
        order = np.argsort(np.linalg.norm(skeleton_points - pos[j], axis=1))
        gaps = np.linalg.norm(skeleton_points[order][:, None] - others[None], axis=-1).min(1) if len(others) else \
            np.full(len(order), np.inf)
        free = np.nonzero(gaps >= min_gap)[0]
        pos[j] = skeleton_points[order[free[0] if len(free) else 0]]
    return pos


def _check_options(template, voxel_resolution, spur_ratio, bend_ratio, max_bone_ratio):
    if template is not None and template not in TEMPLATES:
        raise InputError(f"unknown rig template {template!r}; choose one of {', '.join(TEMPLATES)} "
                         "or none (generic joint names)")
    if not isinstance(voxel_resolution, (int, np.integer)) or not 16 <= voxel_resolution <= 512:
        raise InputError(f"voxel_resolution must be an integer in 16..512, got {voxel_resolution!r}")
    for k, v in (("spur_ratio", spur_ratio), ("bend_ratio", bend_ratio), ("max_bone_ratio", max_bone_ratio)):
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"{k} must be a positive number, got {v!r}")


def auto_rig(mesh: Mesh, template: Optional[str] = None, *, voxel_resolution: int = 96,
             spur_ratio: float = 0.8, bend_ratio: float = 0.5, max_bone_ratio: float = 4.0,
             inside_test: str = "auto") -> Skeleton:
    """A skeleton for a closed mesh from its curve skeleton (voxel thinning; module docstring).

    Args:
        mesh: a closed triangle mesh (one with small holes takes the winding-number test).
        template: ``None`` (generic names ``root``, ``branch{c}_joint{i}``), ``"humanoid"`` or
            ``"quadruped"`` (the demo creature's joint names: pelvis, spine, chest, neck, head,
            {left,right}_{shoulder,elbow,wrist}, {left,right}_{hip,knee,ankle}, optional
            tail_base/tail_mid/tail_tip; a quadruped's front legs are its arms). Left is the
            body's left with z up, a humanoid facing +x (the reference camera): world +y.
        voxel_resolution: voxels along the mesh's longest side, 16..512; a limb needs about two
            voxels of radius to survive thinning; memory and time grow with its cube
            (docs/deform.md, "Speed").
        spur_ratio: a limb tip within (1 + spur_ratio) junction radii of its junction is a spur.
        bend_ratio: a bend deviating by more than bend_ratio limb radii places a joint.
        max_bone_ratio: bones longer than this many limb radii are split (generic joints).
        inside_test: how voxel centres are classified: "parity" (ray parity, closed meshes),
            "winding_number" (tolerates holes, ~20x slower) or "auto" (parity when the welded
            mesh is closed and consistently oriented).
    Returns:
        Skeleton with J joints: rest transforms with identity axes at the joint positions;
        parents first; the root is ``pelvis`` with a template, else the joint nearest the
        interior's centroid.
    """
    _check_options(template, voxel_resolution, spur_ratio, bend_ratio, max_bone_ratio)
    V = np.asarray(mesh.vertices, np.float64)
    F = np.asarray(mesh.faces, np.int64)
    interior = voxel_interior(V, F, int(voxel_resolution), inside_test=inside_test)
    ijk = skeleton_voxels(interior)
    sk_pts = interior.centres(ijk)
    h = interior.spacing
    tree = prune_spurs(voxel_tree(ijk, sk_pts, interior.distance[tuple(ijk.T)]), spur_ratio=spur_ratio)
    graph = branch_graph(trim_tips(tree, tolerance=h))
    inside_pts = interior.centres(np.argwhere(interior.inside))
    if template is None:
        names, parents, pos = _generic_skeleton(graph, inside_pts.mean(0), bend_ratio=bend_ratio,
                                                max_bone_ratio=max_bone_ratio, voxel=h)
    else:
        body_radius = float(interior.distance.max())
        names, parents, pos = _template_skeleton(template, graph, inside_pts, body_radius, bend_ratio=bend_ratio,
                                                 max_bone_ratio=max_bone_ratio, voxel=h)
    pos = move_joints_inside(pos, winding_numbers(V, F, pos) <= 0.5, sk_pts, min_gap=0.5 * h)
    return Skeleton.create(names, parents, positions=pos.astype(np.float32))
