"""Joints of a branch graph: key nodes, bends along branches, splits of long bones; a rooted tree.

Along each branch, bends are the points that the Ramer-Douglas-Peucker simplification keeps at
a tolerance of ``bend_ratio`` times the branch's mean radius (at least 1.5 voxels), so a bend
must stand out from the limb's thickness to count. A bone (between consecutive joints) longer
than ``max_bone_ratio`` mean radii is split into equal parts at path points. Every joint is a
skeleton voxel centre, hence inside the mesh. The root is the joint nearest the centroid.

Generic names: the root is ``root``; a chain is a run of joints that starts below the root or
below a joint with several children and continues through single children; chain c's joints
are ``branch{c}_joint1``, ``branch{c}_joint2``, ... from the root side (chains numbered
breadth-first from 1).
"""

from __future__ import annotations

from collections import deque
from typing import List, Sequence, Tuple

import numpy as np
from jaxtyping import Float

from sculptjax.deform.rig.skeleton_graph import Branch, BranchGraph

__all__ = ["rdp_indices", "split_long_bones", "branch_joint_indices", "generic_joint_tree",
           "root_tree", "generic_names"]


def rdp_indices(points: Float[np.ndarray, "K 3"], tol: float) -> List[int]:
    """Indices (sorted, ends included) the Ramer-Douglas-Peucker simplification keeps at ``tol``."""
    keep = {0, len(points) - 1}
    stack = [(0, len(points) - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        a, b = points[i], points[j]
        ab = b - a
        L = float(np.linalg.norm(ab))
        seg = points[i + 1:j] - a
        if L > 1e-12:
            d = np.linalg.norm(np.cross(seg, ab / L), axis=1)
        else:
            d = np.linalg.norm(seg, axis=1)
        k = int(np.argmax(d))
        if d[k] > tol:
            keep.add(i + 1 + k)
            stack += [(i, i + 1 + k), (i + 1 + k, j)]
    return sorted(keep)


def _arc(points: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def split_long_bones(points: Float[np.ndarray, "K 3"], keep: Sequence[int], max_length: float) -> List[int]:
    """Add path indices so that no bone between kept indices is longer than ``max_length``."""
    s = _arc(points)
    out = [keep[0]]
    for i, j in zip(keep[:-1], keep[1:]):
        n = int(np.ceil((s[j] - s[i]) / max_length)) if max_length > 0 else 1
        for q in range(1, n):
            k = int(np.argmin(np.abs(s[i:j + 1] - (s[i] + (s[j] - s[i]) * q / n)))) + i
            if out[-1] < k < j:
                out.append(k)
        out.append(j)
    return out


def branch_joint_indices(br: Branch, *, bend_ratio: float, max_bone_ratio: float, voxel: float) -> List[int]:
    """Path indices of a branch's joints: its ends, its bends and the splits of long bones."""
    r = float(np.mean(br.radii))
    keep = rdp_indices(br.points, max(bend_ratio * r, 1.5 * voxel))
    return split_long_bones(br.points, keep, max_bone_ratio * max(r, voxel))


def generic_joint_tree(graph: BranchGraph, *, bend_ratio: float, max_bone_ratio: float,
                       voxel: float) -> Tuple[np.ndarray, List[Tuple[int, int]]]:
    """Joint positions (J, 3) and undirected bones [(a, b)]: key nodes first, then branch joints."""
    pos = [p for p in graph.positions]
    bones = []
    for br in graph.branches:
        idx = branch_joint_indices(br, bend_ratio=bend_ratio, max_bone_ratio=max_bone_ratio, voxel=voxel)
        prev = br.a
        for k in idx[1:-1]:
            pos.append(br.points[k])
            bones.append((prev, len(pos) - 1))
            prev = len(pos) - 1
        bones.append((prev, br.b))
    return np.asarray(pos, np.float64).reshape(-1, 3), bones


def root_tree(num: int, bones: Sequence[Tuple[int, int]], root: int) -> Tuple[List[int], List[int]]:
    """Breadth-first order from ``root`` and each joint's parent in that order (-1 for the root).

    Returns (order, parents): ``order[i]`` is the old index of new joint i; ``parents[i]`` is a
    new index smaller than i. Joints not connected to the root are dropped.
    """
    adj = [[] for _ in range(num)]
    for a, b in bones:
        adj[a].append(b)
        adj[b].append(a)
    order, parent_old, seen = [root], {root: -1}, {root}
    queue = deque([root])
    while queue:
        u = queue.popleft()
        for v in sorted(adj[u]):
            if v not in seen:
                seen.add(v)
                parent_old[v] = u
                order.append(v)
                queue.append(v)
    new = {old: i for i, old in enumerate(order)}
    parents = [-1 if parent_old[o] < 0 else new[parent_old[o]] for o in order]
    return order, parents


def generic_names(parents: Sequence[int], prefix: str = "branch", start: int = 1) -> List[str]:
    """``root`` and ``{prefix}{c}_joint{i}`` names for a tree in parents-first order (docstring)."""
    children = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    names = [""] * len(parents)
    chain, pos_in_chain = {}, {}
    c = start - 1
    for j, p in enumerate(parents):
        if p < 0:
            names[j] = "root"
            continue
        if parents[p] < 0 or len(children[p]) != 1:
            c += 1
            chain[j], pos_in_chain[j] = c, 1
        else:
            chain[j], pos_in_chain[j] = chain[p], pos_in_chain[p] + 1
        names[j] = f"{prefix}{chain[j]}_joint{pos_in_chain[j]}"
    return names
