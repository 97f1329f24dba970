"""Deformations and edits: FK + LBS, skinning weights, ARAP, cages, lattices, rigid edits, carving,
composition and YAML edit specs."""

from sculptjax.deform.arap import (ArapData, ArapResult, arap, arap_energy, arap_precompute,
                                   arap_rotations, arap_solve)
from sculptjax.deform.rotations import (axis_angle_to_matrix, euler_to_matrix, fit_rotations,
                                        matrix_to_quaternion, quaternion_to_matrix, rotation_about_axis)

__all__ = ["ArapData", "ArapResult", "arap", "arap_energy", "arap_precompute", "arap_rotations",
           "arap_solve", "axis_angle_to_matrix", "euler_to_matrix", "fit_rotations",
           "matrix_to_quaternion", "quaternion_to_matrix", "rotation_about_axis"]
