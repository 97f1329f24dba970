"""The editor's 'auto-rig' button: the automatic rig of ``sculptjax.deform``."""

from __future__ import annotations

from sculptjax.core.mesh import Mesh
from sculptjax.core.skeleton import Skeleton
from sculptjax.errors import InputError

__all__ = ["automatic_rig"]


def automatic_rig(mesh: Mesh) -> Skeleton:
    """A curve skeleton of ``mesh`` with generic joint names (``sculptjax.deform.auto_rig``)."""
    try:
        from sculptjax.deform.rig import auto_rig
    except ImportError:
        raise InputError("automatic rigging is not part of this installation (sculptjax.deform.rig is "
                         "missing); load a skeleton with --skeleton FILE.json") from None
    return auto_rig(mesh)
