"""Pure edits of a rest-pose skeleton: move, add, delete, reparent and mirror joints.

Every function returns a new ``core.Skeleton`` (parents before children, as it requires) and
raises ``InputError`` naming the joint when an edit is impossible.
"""

from __future__ import annotations

from typing import Dict, List, Optional, Sequence

import numpy as np
from jaxtyping import Float

from sculptjax.core.skeleton import Skeleton
from sculptjax.errors import InputError

__all__ = ["move_joint", "add_joint", "delete_joint", "reparent_joint", "mirror_joints", "mirror_name",
           "descendants"]

SIDES = (("left_", "right_"), ("l_", "r_"), ("left", "right"))


def _tree(names: Sequence[str], parent_names: Dict[str, Optional[str]]):
    """The joints as a networkx graph with an edge parent -> child."""
    import networkx as nx

    g = nx.DiGraph()
    g.add_nodes_from(names)
    g.add_edges_from((p, n) for n, p in parent_names.items() if p is not None)
    return g


def _rebuild(names: Sequence[str], parent_names: Dict[str, Optional[str]], rest: Dict[str, np.ndarray]) -> Skeleton:
    """A skeleton from name-keyed parents and transforms, reordered so parents come first.

    networkx's lexicographic topological sort keyed by the current position: of the joints whose
    parent is placed, the earliest goes next, so an order that is already valid stays as it is.
    """
    import networkx as nx

    position = {n: i for i, n in enumerate(names)}
    g = _tree(names, parent_names)
    try:
        order = list(nx.lexicographical_topological_sort(g, key=position.__getitem__))
    except nx.NetworkXUnfeasible:
        cycle = [u for u, _ in nx.find_cycle(g)]
        raise InputError(f"the joints {cycle} form a cycle; a joint cannot be its own ancestor") from None
    index = {n: i for i, n in enumerate(order)}
    parents = [-1 if parent_names[n] is None else index[parent_names[n]] for n in order]
    return Skeleton.create(order, parents, rest_transforms=np.stack([rest[n] for n in order]))


def _parts(sk: Skeleton):
    rest = np.asarray(sk.rest_transforms, np.float64)
    parent_names = {n: (None if p < 0 else sk.names[p]) for n, p in zip(sk.names, sk.parents)}
    return list(sk.names), parent_names, {n: rest[i] for i, n in enumerate(sk.names)}


def descendants(sk: Skeleton, name: str) -> List[str]:
    """The joints below ``name`` (children, grandchildren, ...), in the skeleton's order."""
    import networkx as nx

    sk.index(name)
    names, parent_names, _ = _parts(sk)
    below = nx.descendants(_tree(names, parent_names), name)
    return [n for n in names if n in below]


def move_joint(sk: Skeleton, name: str, position: Float[np.ndarray, "3"]) -> Skeleton:
    """Move one joint's rest position (its children stay where they are)."""
    names, parents, rest = _parts(sk)
    sk.index(name)
    p = np.asarray(position, np.float64)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise InputError(f"joint position must be three finite numbers, got {position!r}")
    rest[name] = rest[name].copy()
    rest[name][:3, 3] = p
    return _rebuild(names, parents, rest)


def add_joint(sk: Optional[Skeleton], parent: Optional[str], position, name: Optional[str] = None) -> Skeleton:
    """Add a joint at ``position`` (identity axes) under ``parent`` (None: a new root)."""
    names, parents, rest = _parts(sk) if sk is not None else ([], {}, {})
    if parent is not None and parent not in parents:
        raise InputError(f"unknown parent joint {parent!r}; this skeleton has {names}")
    if name is None:
        k = len(names)
        while f"joint{k}" in parents:
            k += 1
        name = f"joint{k}"
    if name in parents:
        raise InputError(f"a joint named {name!r} exists already")
    T = np.eye(4)
    T[:3, 3] = np.asarray(position, np.float64)
    if not np.all(np.isfinite(T)):
        raise InputError(f"joint position must be three finite numbers, got {position!r}")
    return _rebuild(names + [name], {**parents, name: parent}, {**rest, name: T})


def delete_joint(sk: Skeleton, name: str) -> Optional[Skeleton]:
    """Remove a joint; its children hang from its parent. None when the last joint goes."""
    names, parents, rest = _parts(sk)
    sk.index(name)
    up = parents.pop(name)
    rest.pop(name)
    names.remove(name)
    parents = {n: (up if p == name else p) for n, p in parents.items()}
    return _rebuild(names, parents, rest) if names else None


def reparent_joint(sk: Skeleton, name: str, parent: Optional[str]) -> Skeleton:
    """Hang ``name`` (with its subtree) from ``parent`` (None: make it a root)."""
    names, parents, rest = _parts(sk)
    sk.index(name)
    if parent is not None:
        sk.index(parent)
        if parent == name or parent in descendants(sk, name):
            raise InputError(f"cannot hang {name!r} from {parent!r}: {parent!r} lies below it")
    parents[name] = parent
    return _rebuild(names, parents, rest)


def mirror_name(name: str, source: str = "left") -> Optional[str]:
    """The other side's name of a sided joint name (``left_elbow`` -> ``right_elbow``), else None."""
    for a, b in SIDES:
        src, dst = (a, b) if source == "left" else (b, a)
        if name.startswith(src):
            return dst + name[len(src):]
    return None


def mirror_joints(sk: Skeleton, source: str = "left", plane_y: float = 0.0) -> Skeleton:
    """Copy the ``source`` side's joints onto the other side, reflected in the plane y = plane_y.

    The creature convention is +y = left. Existing other-side joints are moved, missing ones added
    (their parent the mirror of the source joint's parent, or the same parent when unsided).
    """
    if source not in ("left", "right"):
        raise InputError(f"mirror source must be left or right, got {source!r}")
    names, parents, rest = _parts(sk)
    S = np.diag([1.0, -1.0, 1.0])
    sided = [n for n in names if mirror_name(n, source) is not None]
    if not sided:
        raise InputError(f"no joint name starts with {source}_ (or {source[0]}_): nothing to mirror")
    for n in sided:
        m = mirror_name(n, source)
        T = rest[n].copy()
        T[:3, :3] = S @ T[:3, :3] @ S
        T[1, 3] = 2.0 * plane_y - T[1, 3]
        rest[m] = T
        if m not in parents:
            names.append(m)
            p = parents[n]
            parents[m] = None if p is None else (mirror_name(p, source) if mirror_name(p, source) else p)
    return _rebuild(names, parents, rest)
