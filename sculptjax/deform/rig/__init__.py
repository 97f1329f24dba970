"""Automatic rigging: curve skeleton by voxel thinning, joints, template names."""

from sculptjax.deform.rig.auto_rig import RIG_TEMPLATES, auto_rig

__all__ = ["auto_rig", "RIG_TEMPLATES"]
