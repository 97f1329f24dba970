"""Voxel skeleton -> tree -> branches, with short spurs pruned and junction clusters merged.

Skeleton voxels are graph nodes joined to their 26-neighbours (edge length = centre distance,
``networkx``); the minimum spanning tree removes the small cycles that thinning leaves at
junctions (and breaks the loop of a handle, should the shape have one). Key nodes are the tree's
ends (degree 1) and branch points (degree >= 3); a branch is the voxel path between two key nodes.

Pruning: a leaf branch is a spur when its tip lies less than ``spur_ratio`` times the junction's
radius r_j beyond the junction's inscribed ball, i.e. |tip - junction| - r_j < spur_ratio r_j (a
bump on a thick part: an ear on a head, a stub on a torso), or less than ``min_spur`` (world
units) beyond it. The straight distance, not the path length, measures the overhang: thinning
lets a spur's path wander inside the thick part. All spurs of a pass go together (removing one
ear first would turn the head's junction into a path voxel and let the other ear pass for the
head's tip); passes repeat until none is left, and a pass in which every tip is a spur keeps the
one that overhangs most. A tip inside the ball of a thicker point of its own limb is then pulled
back to that point (``trim_tips``). Branch points closer together than the larger of their radii
are merged (thinning splits one anatomical junction into several).

Notation: r radius (distance to the outside) at a skeleton voxel, world units.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Tuple

import networkx as nx
import numpy as np
from jaxtyping import Float, Int

__all__ = ["Branch", "BranchGraph", "voxel_tree", "prune_spurs", "trim_tips", "branch_graph"]


@dataclass(frozen=True)
class Branch:
    """A path between two key nodes: ``points`` (K, 3) world, ``radii`` (K,), ends ``a``, ``b``."""

    a: int
    b: int
    points: Float[np.ndarray, "K 3"]
    radii: Float[np.ndarray, "K"]

    @property
    def length(self) -> float:
        return float(np.linalg.norm(np.diff(self.points, axis=0), axis=1).sum())

    def oriented(self, start: int) -> "Branch":
        """The same branch running from key node ``start``."""
        if start == self.a:
            return self
        return Branch(self.b, self.a, self.points[::-1], self.radii[::-1])


@dataclass(frozen=True)
class BranchGraph:
    """Key nodes (positions (K, 3), radii (K,)) and the branches between them (a tree)."""

    positions: Float[np.ndarray, "K 3"]
    radii: Float[np.ndarray, "K"]
    branches: Tuple[Branch, ...]

    def degree(self, node: int) -> int:
        return sum((br.a == node) + (br.b == node) for br in self.branches)

    def leaves(self) -> List[int]:
        """Indices of the branches that end at a degree-1 key node."""
        return [i for i, br in enumerate(self.branches)
                if self.degree(br.a) == 1 or self.degree(br.b) == 1]


def voxel_tree(ijk: Int[np.ndarray, "N 3"], points: Float[np.ndarray, "N 3"],
               radii: Float[np.ndarray, "N"]) -> nx.Graph:
    """Minimum spanning tree of the 26-neighbour graph of skeleton voxels (largest component).

    Nodes are voxel numbers with attributes ``pos`` (world) and ``r`` (radius).
    """
    g = nx.Graph()
    for n in range(len(ijk)):
        g.add_node(n, pos=points[n], r=float(radii[n]))
    index = {tuple(v): n for n, v in enumerate(np.asarray(ijk).tolist())}
    offsets = [(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)
               if (dx, dy, dz) > (0, 0, 0)]
    for n, (i, j, k) in enumerate(np.asarray(ijk).tolist()):
        for dx, dy, dz in offsets:
            m = index.get((i + dx, j + dy, k + dz))
            if m is not None:
                g.add_edge(n, m, weight=float(np.linalg.norm(points[n] - points[m])))
    biggest = max(nx.connected_components(g), key=len)
    return nx.minimum_spanning_tree(g.subgraph(biggest).copy())


def _leaf_paths(tree: nx.Graph) -> List[List[int]]:
    """Paths from each degree-1 node to the first node of degree >= 3 (that node last)."""
    paths = []
    for leaf in [n for n in tree if tree.degree(n) == 1]:
        path, prev, cur = [leaf], None, leaf
        while True:
            nxt = [m for m in tree[cur] if m != prev]
            if len(nxt) != 1:
                break
            prev, cur = cur, nxt[0]
            path.append(cur)
            if tree.degree(cur) != 2:
                break
        if tree.degree(path[-1]) >= 3:
            paths.append(path)
    return paths


def _path_length(tree: nx.Graph, path: List[int]) -> float:
    return float(sum(tree[a][b]["weight"] for a, b in zip(path[:-1], path[1:])))


def prune_spurs(tree: nx.Graph, *, spur_ratio: float = 0.8, min_spur: float = 0.0) -> nx.Graph:
    """Remove leaf paths whose tip overhangs their junction's ball by little (module docstring)."""
    tree = tree.copy()
    while True:
        paths = _leaf_paths(tree)
        spurs = []
        for path in paths:
            rj = tree.nodes[path[-1]]["r"]
            overhang = float(np.linalg.norm(tree.nodes[path[0]]["pos"] - tree.nodes[path[-1]]["pos"])) - rj
            if overhang < max(spur_ratio * rj, min_spur):
                spurs.append((overhang, path))
        if not spurs:
            return tree
        if len(spurs) == len(paths):  # all tips are bumps: keep the longest as the shape's one limb
            spurs.remove(max(spurs, key=lambda t: t[0]))
            if not spurs:
                return tree
        for _, path in spurs:
            tree.remove_nodes_from(path[:-1])


def trim_tips(tree: nx.Graph, *, tolerance: float) -> nx.Graph:
    """Pull each limb tip back to the thickest path point whose inscribed ball contains it.

    Thinning may run a limb on through a blob into a bump (a head into one ear when the other
    ear left no branch); the tip then lies inside the blob's ball, and the blob's centre is the
    limb's real end. Radii within ``tolerance`` of the largest count as equal, and the point
    nearest the tip among them wins (a cylinder's tip stays where it is).
    """
    tree = tree.copy()
    for leaf in [n for n in tree if tree.degree(n) == 1]:
        if leaf not in tree or tree.degree(leaf) != 1:
            continue
        path, prev, cur = [leaf], None, leaf
        while True:
            nxt = [m for m in tree[cur] if m != prev]
            if len(nxt) != 1 or tree.degree(nxt[0]) != 2:
                break
            prev, cur = cur, nxt[0]
            path.append(cur)
        tip = tree.nodes[leaf]["pos"]
        r = np.asarray([tree.nodes[n]["r"] for n in path])
        d = np.asarray([np.linalg.norm(tree.nodes[n]["pos"] - tip) for n in path])
        cand = np.nonzero(d < r)[0]
        if len(cand) == 0:
            continue
        best = int(cand[np.nonzero(r[cand] >= r[cand].max() - tolerance)[0][0]])
        tree.remove_nodes_from(path[:best])
    return tree


def _trace(tree: nx.Graph, start: int, first: int, key: set) -> List[int]:
    path, prev, cur = [start, first], start, first
    while cur not in key:
        nxt = [m for m in tree[cur] if m != prev]
        prev, cur = cur, nxt[0]
        path.append(cur)
    return path


def _merge_close_junctions(tree: nx.Graph, key: set) -> Dict[int, int]:
    """Map each branch point to a representative: branch points joined by a path shorter than
    the larger of their radii form one cluster, represented by its member of largest radius."""
    junctions = [n for n in key if tree.degree(n) >= 3]
    cluster = nx.Graph()
    cluster.add_nodes_from(junctions)
    for j in junctions:
        for first in tree[j]:
            path = _trace(tree, j, first, key)
            end = path[-1]
            if end in cluster and end != j:
                if _path_length(tree, path) < max(tree.nodes[j]["r"], tree.nodes[end]["r"]):
                    cluster.add_edge(j, end)
    rep = {}
    for comp in nx.connected_components(cluster):
        head = max(comp, key=lambda n: (tree.nodes[n]["r"], -n))
        rep.update({n: head for n in comp})
    return rep


def branch_graph(tree: nx.Graph) -> BranchGraph:
    """Key nodes and branches of a voxel tree, close branch points merged (module docstring)."""
    if tree.number_of_nodes() == 1:
        (n,) = tree.nodes
        return BranchGraph(np.asarray([tree.nodes[n]["pos"]]), np.asarray([tree.nodes[n]["r"]]), ())
    key = {n for n in tree if tree.degree(n) != 2}
    rep = _merge_close_junctions(tree, key)
    seen, raw = set(), []
    for s in sorted(key):
        for first in tree[s]:
            path = _trace(tree, s, first, key)
            edge = (min(path[0], path[-1]), max(path[0], path[-1]), tuple(sorted((path[1], path[-2]))))
            if edge in seen:
                continue
            seen.add(edge)
            a, b = rep.get(path[0], path[0]), rep.get(path[-1], path[-1])
            if a == b:  # a short link inside a merged cluster
                continue
            raw.append((a, b, path))
    nodes = sorted({a for a, _, _ in raw} | {b for _, b, _ in raw})
    number = {n: i for i, n in enumerate(nodes)}
    pos = np.asarray([tree.nodes[n]["pos"] for n in nodes], np.float64)
    rad = np.asarray([tree.nodes[n]["r"] for n in nodes], np.float64)
    branches = []
    for a, b, path in raw:
        pts = np.asarray([tree.nodes[n]["pos"] for n in path], np.float64)
        rs = np.asarray([tree.nodes[n]["r"] for n in path], np.float64)
        pts[0], pts[-1] = pos[number[a]], pos[number[b]]  # merged ends sit on their representative
        branches.append(Branch(number[a], number[b], pts, rs))
    return BranchGraph(pos, rad, tuple(branches))
