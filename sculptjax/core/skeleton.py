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
        return cls(jnp.asarray(rt), names, parents)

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
    def from_dict(cls, d: dict) -> "Skeleton":
        try:
            return cls.create(d["names"], d["parents"], rest_transforms=d["rest_transforms"])
        except KeyError as e:
            raise InputError(f"skeleton file lacks the key {e.args[0]!r} "
                             "(need names, parents, rest_transforms)") from None
