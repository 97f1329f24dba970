"""Template skeletons (humanoid, quadruped) matched to the limbs of a branch graph.

Body frame: up u = world +z; forward f = world +x for the humanoid (it faces the reference
camera, which sits on +x), and for the quadruped the major horizontal axis of the interior,
with both signs tried; left l = u x f (so a humanoid's left is world +y, the image right of the
reference view, as for the demo creature). A limb tip's features are its offset from the body
centroid in (f, l, u), each divided by the interior's largest extent along that axis, and its
thickness (mean radius over the body's largest radius).

Matching: the leaf branches (tip = a degree-1 key node) are assigned to the template's required
limbs by the Hungarian method on the squared feature distance to each limb's canonical
features; an optional limb (tail) takes the best remaining leaf if its cost is below
``OPTIONAL_COST``. Within a limb, the first joint sits where the branch leaves its junction's
inscribed ball, the last at the tip, a middle one (elbow, knee) at the limb's strongest bend
when that lies in the middle half of the limb (a knee, not the turn of a foot), else at half
its length. The spine joints follow: pelvis and chest at the means of the hip and shoulder
joints, spine at the point of the skeleton path between the two hubs nearest their midpoint.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Tuple

import numpy as np
from scipy.optimize import linear_sum_assignment

from sculptjax.deform.rig.skeleton_graph import Branch, BranchGraph
from sculptjax.errors import InputError

__all__ = ["Limb", "Template", "TEMPLATES", "OPTIONAL_COST", "body_frames", "match_limbs",
           "limb_joint_indices", "resample_branch"]

OPTIONAL_COST = 1.0


@dataclass(frozen=True)
class Limb:
    """A template limb: role, canonical tip (forward, left, up, thickness), joint names from the
    body outward, the spine joint it hangs from, and whether a match must have it."""

    role: str
    tip: Tuple[float, float, float, float]
    names: Tuple[str, ...]
    hub: str
    required: bool = True


@dataclass(frozen=True)
class Template:
    name: str
    limbs: Tuple[Limb, ...]
    forward: str  # "x": world +x; "major": the interior's major horizontal axis, both signs tried


_ARM = ("shoulder", "elbow", "wrist")
_LEG = ("hip", "knee", "ankle")
_TAIL = ("tail_base", "tail_mid", "tail_tip")


def _side(names, side):
    return tuple(f"{side}_{n}" for n in names)


TEMPLATES: Dict[str, Template] = {
    "humanoid": Template("humanoid", (
        Limb("head", (0.0, 0.0, 1.0, 0.8), ("neck", "head"), "chest"),
        Limb("left_arm", (0.0, 1.0, 0.1, 0.3), _side(_ARM, "left"), "chest"),
        Limb("right_arm", (0.0, -1.0, 0.1, 0.3), _side(_ARM, "right"), "chest"),
        Limb("left_leg", (0.0, 0.35, -1.0, 0.4), _side(_LEG, "left"), "pelvis"),
        Limb("right_leg", (0.0, -0.35, -1.0, 0.4), _side(_LEG, "right"), "pelvis"),
        Limb("tail", (-1.0, 0.0, -0.2, 0.2), _TAIL, "pelvis", required=False),
    ), forward="x"),
    # front legs carry the arm names, hind legs the leg names: one vocabulary for pose edits
    "quadruped": Template("quadruped", (
        Limb("head", (1.0, 0.0, 0.5, 0.6), ("neck", "head"), "chest"),
        Limb("left_arm", (0.6, 0.5, -1.0, 0.3), _side(_ARM, "left"), "chest"),
        Limb("right_arm", (0.6, -0.5, -1.0, 0.3), _side(_ARM, "right"), "chest"),
        Limb("left_leg", (-0.6, 0.5, -1.0, 0.3), _side(_LEG, "left"), "pelvis"),
        Limb("right_leg", (-0.6, -0.5, -1.0, 0.3), _side(_LEG, "right"), "pelvis"),
        Limb("tail", (-1.0, 0.0, 0.3, 0.15), _TAIL, "pelvis", required=False),
    ), forward="major"),
}


def body_frames(template: Template, inside_points: np.ndarray) -> List[np.ndarray]:
    """Candidate (3, 3) frames, rows (forward, left, up), for the template's forward rule."""
    up = np.array([0.0, 0.0, 1.0])
    if template.forward == "x":
        fwds = [np.array([1.0, 0.0, 0.0])]
    else:
        xy = inside_points[:, :2] - inside_points[:, :2].mean(0)
        _, vecs = np.linalg.eigh(xy.T @ xy)
        major = np.array([vecs[0, 1], vecs[1, 1], 0.0])
        fwds = [major, -major]
    return [np.stack([f, np.cross(up, f), up]) for f in fwds]


def _leaf_branches(graph: BranchGraph) -> List[Branch]:
    out = []
    for i in graph.leaves():
        br = graph.branches[i]
        # orient from the junction to the tip (a lone branch: from its thicker end)
        if graph.degree(br.b) == 1 and (graph.degree(br.a) != 1 or graph.radii[br.a] >= graph.radii[br.b]):
            out.append(br)
        else:
            out.append(br.oriented(br.b))
    return out


def _features(leaves, frame, inside_points, body_radius):
    """(leaves, 4): tip offset in the frame over the interior's extent, mean radius over the body's."""
    c = inside_points.mean(0)
    ext = np.maximum(np.abs((inside_points - c) @ frame.T).max(0), 1e-12)
    return np.asarray([np.concatenate([((br.points[-1] - c) @ frame.T) / ext,
                                       [float(br.radii.mean()) / max(body_radius, 1e-12)]]) for br in leaves])


def match_limbs(template: Template, graph: BranchGraph, inside_points: np.ndarray, body_radius: float):
    """Assign leaf branches to the template's limbs -> ({role: branch}, [unassigned branches]).

    Raises InputError when the skeleton has fewer limb tips than the template's required limbs.
    """
    leaves = _leaf_branches(graph)
    required = [lb for lb in template.limbs if lb.required]
    if len(leaves) < len(required):
        raise InputError(
            f"the curve skeleton of this mesh has {len(leaves)} limb tips, the {template.name} template "
            f"needs {len(required)} ({', '.join(lb.role for lb in required)}); rig it without a template "
            "(generic names) or raise voxel_resolution if thin limbs were lost")
    best = None
    for frame in body_frames(template, inside_points):
        feats = _features(leaves, frame, inside_points, body_radius)
        canon = np.asarray([lb.tip for lb in template.limbs])
        cost = ((feats[:, None, :] - canon[None]) ** 2).sum(-1)  # leaves x limbs
        req = [k for k, lb in enumerate(template.limbs) if lb.required]
        rows, cols = linear_sum_assignment(cost[:, req])
        assign = {req[c]: r for r, c in zip(rows, cols)}
        total = float(cost[rows, [req[c] for c in cols]].sum())
        free = [r for r in range(len(leaves)) if r not in assign.values()]
        for k, lb in enumerate(template.limbs):
            if not lb.required and free:
                r = min(free, key=lambda r: cost[r, k])
                if cost[r, k] < OPTIONAL_COST:
                    assign[k] = r
                    free.remove(r)
                    total += float(cost[r, k])
        if best is None or total < best[0]:
            best = (total, assign, free)
    _, assign, free = best
    roles = {template.limbs[k].role: leaves[r] for k, r in assign.items()}
    return roles, [leaves[r] for r in free]


def resample_branch(br: Branch, count: int) -> Branch:
    """The branch with ``count`` points evenly spaced along its path (radii interpolated).

    A limb whose path has fewer points than joints is resampled so that each joint gets a point
    of its own; raises InputError for a limb of zero length, which no joints can share.
    """
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(br.points, axis=0), axis=1))])
    if not s[-1] > 0:
        raise InputError(f"a limb of the curve skeleton has zero length, too short for {count} joints: rig "
                         "the mesh without a template (generic names) or raise voxel_resolution")
    t = np.linspace(0.0, s[-1], count)
    pts = np.stack([np.interp(t, s, br.points[:, k]) for k in range(3)], -1)
    return Branch(br.a, br.b, pts, np.interp(t, s, br.radii))


def limb_joint_indices(br: Branch, count: int, bend_tol: float) -> List[int]:
    """Path indices (strictly increasing) of ``count`` joints on a limb from its junction to its tip.

    Raises InputError when the path has fewer points than joints (:func:`resample_branch` first).
    """
    pts = br.points
    if len(pts) < count:
        raise InputError(f"a limb path of {len(pts)} points cannot hold {count} distinct joints")
    d0 = np.linalg.norm(pts - pts[0], axis=1)
    out = np.nonzero(d0 >= br.radii[0])[0]
    first = int(out[0]) if len(out) and out[0] < len(pts) - 1 else len(pts) // 2
    last = len(pts) - 1
    first = min(first, max(last - count + 1, 0))
    if count == 1:
        return [last]
    if count == 2:
        return [first, last]
    idx = [first]
    seg = pts[first:last + 1]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(seg, axis=0), axis=1))])
    frac = s / max(float(s[-1]), 1e-12)
    chord = seg[-1] - seg[0]
    L = float(np.linalg.norm(chord))
    dev = np.linalg.norm(np.cross(seg - seg[0], chord / L), axis=1) if L > 1e-12 else np.zeros(len(seg))
    for q in range(1, count - 1):
        lo, hi = (q - 0.5) / (count - 1), (q + 0.5) / (count - 1)
        # the limb's strongest bend, if it lies in this joint's share of the limb (a knee, not
        # the turn of a foot at the end); else the joint's share's midpoint
        k = int(np.argmax(dev))
        if not (dev[k] > bend_tol and lo <= frac[k] <= hi):
            k = int(np.argmin(np.abs(frac - q / (count - 1))))
        idx.append(first + k)
    idx.append(last)
    # strictly increasing on short limbs: room after each joint for the ones that follow
    for i in range(1, len(idx)):
        idx[i] = max(idx[i], idx[i - 1] + 1)
    for i in range(len(idx) - 2, -1, -1):
        idx[i] = min(idx[i], idx[i + 1] - 1)
    return idx
