"""Skeleton pytree: joint names, parent indices and rest-pose joint transforms.

Notation: J joints. ``rest_transforms[j]`` is the 4x4 world transform of joint j in the rest
pose (its origin is the joint position; its axes are the joint's local frame). Parents precede
children, the root has parent -1.
"""

from __future__ import annotations

from typing import Sequence, Tuple

import jax.numpy as jnp
import numpy as np
from flax import struct
from jaxtyping import Array, Float

from sculptjax.core.arrays import device_array
from sculptjax.errors import InputError

__all__ = ["Skeleton"]


@struct.dataclass
class Skeleton:
    """A kinematic tree.

    Fields:
        rest_transforms: (J, 4, 4) float32 world transforms of the joints in the rest pose.
        names: J joint names (static).
        parents: J parent indices, -1 for a root (static; parents come before children).
    """

    rest_transforms: Float[Array, "J 4 4"]
    names: Tuple[str, ...] = struct.field(pytree_node=False)
    parents: Tuple[int, ...] = struct.field(pytree_node=False)

    @classmethod
    def create(cls, names: Sequence[str], parents: Sequence[int], rest_transforms=None,
               positions=None) -> "Skeleton":
        """Validate and build; give either full rest transforms or joint positions (identity axes)."""
        names = tuple(str(n) for n in names)
        parents = tuple(int(p) for p in parents)
        J = len(names)
        if len(parents) != J:
            raise InputError(f"{J} joint names but {len(parents)} parents")
        if len(set(names)) != J:
            dup = sorted({n for n in names if names.count(n) > 1})
            raise InputError(f"joint names must be unique; repeated: {dup}")
        for j, p in enumerate(parents):
            if not (-1 <= p < j):
                raise InputError(
                    f"joint {names[j]!r} has parent {p}; parents must precede children (-1 for a root)")
        if (rest_transforms is None) == (positions is None):
            raise InputError("give exactly one of rest_transforms (J,4,4) or positions (J,3)")
        if positions is not None:
            pos = np.asarray(positions, np.float32)
            if pos.shape != (J, 3):
                raise InputError(f"positions must have shape ({J}, 3), got {pos.shape}")
            rt = np.tile(np.eye(4, dtype=np.float32), (J, 1, 1))
            rt[:, :3, 3] = pos
        else:
            rt = np.asarray(rest_transforms, np.float32)
            if rt.shape != (J, 4, 4):
                raise InputError(f"rest_transforms must have shape ({J}, 4, 4), got {rt.shape}")
        if not np.all(np.isfinite(rt)):
            raise InputError("rest_transforms contain NaN or inf")
        return cls(device_array(rt), names, parents)

    @property
    def num_joints(self) -> int:
        return len(self.names)

    @property
    def positions(self) -> Float[Array, "J 3"]:
        return self.rest_transforms[:, :3, 3]

    def index(self, name: str) -> int:
        """Index of a joint by name; InputError listing the known names otherwise."""
        try:
            return self.names.index(name)
        except ValueError:
            raise InputError(f"unknown joint {name!r}; this skeleton has {list(self.names)}") from None

    def to_dict(self) -> dict:
        return {"names": list(self.names), "parents": list(self.parents),
                "rest_transforms": np.asarray(self.rest_transforms).tolist()}

    @classmethod
    def from_dict(cls, d, source: str = "skeleton") -> "Skeleton":
        """From ``{names: [str], parents: [int], rest_transforms: [[4x4]]}``; ``source`` names the
        file in every InputError (wrong types, a missing key, inconsistent lengths)."""
        if not isinstance(d, dict):
            raise InputError(f"{source}: a skeleton must be a JSON object with names, parents and "
                             f"rest_transforms, got a {type(d).__name__}")
        missing = [k for k in ("names", "parents", "rest_transforms") if k not in d]
        if missing:
            raise InputError(f"{source}: lacks the key {missing[0]!r} (need names, parents, rest_transforms)")
        names, parents, rt = d["names"], d["parents"], d["rest_transforms"]
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise InputError(f"{source}: names must be a list of strings, got {names!r}"[:300])
        if not isinstance(parents, list) or not all(isinstance(p, int) and not isinstance(p, bool)
                                                    for p in parents):
            raise InputError(f"{source}: parents must be a list of integers (-1 for a root), got {parents!r}"[:300])
        if not isinstance(rt, list) or not all(_is_matrix4(m) for m in rt):
            raise InputError(f"{source}: rest_transforms must be a list of 4x4 lists of numbers")
        try:
            return cls.create(names, parents, rest_transforms=rt)
        except InputError as e:
            raise InputError(f"{source}: {e}") from None

    @classmethod
    def load(cls, path) -> "Skeleton":
        """Read a skeleton JSON file (see ``from_dict``); every error names the file."""
        import json
        from pathlib import Path

        p = Path(path)
        if not p.is_file():
            raise InputError(f"skeleton file {p} does not exist")
        try:
            d = json.loads(p.read_text())
        except (ValueError, UnicodeDecodeError) as e:
            raise InputError(f"skeleton file {p} is not valid JSON: {e}") from None
        return cls.from_dict(d, source=f"skeleton file {p}")


def _is_matrix4(m) -> bool:
    num = lambda x: isinstance(x, (int, float)) and not isinstance(x, bool)  # noqa: E731
    return isinstance(m, list) and len(m) == 4 and all(
        isinstance(r, list) and len(r) == 4 and all(num(x) for x in r) for r in m)
