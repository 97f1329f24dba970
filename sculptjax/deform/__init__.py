"""Deformations and edits: FK + LBS, skinning weights, automatic rigging, ARAP, cages, lattices,
rigid edits, carving, composition and YAML edit specs."""

from sculptjax.deform.arap import (ArapData, ArapResult, arap, arap_energy, arap_precompute,
                                   arap_rotations, arap_solve)
from sculptjax.deform.arap_layout import ArapLayout, arap_data_at, arap_layout
from sculptjax.deform.carve import MOLDS, carve, mold_mesh, to_manifold
from sculptjax.deform.compose import PRIMITIVES, add_object, merge_meshes, primitive_mesh
from sculptjax.deform.edit_spec import (OPS, EditOp, EditResult, EditSpec, apply_edits, load_edit_spec,
                                        parse_edit_spec, spec_camera)
from sculptjax.deform.cage import cage_deform, mean_value_coordinates
from sculptjax.deform.edit_outputs import write_edit_outputs
from sculptjax.deform.edit_params import EditParams, edit_params
from sculptjax.deform.edit_fn import EditProgram, build_edit_program, make_edit_fn
from sculptjax.deform.lattice import ffd, lattice_rest, lattice_weights
from sculptjax.deform.rigid import (apply_transform, axis_vector, rotation_transform, scale_transform,
                                    surface_centroid, translation_transform)
from sculptjax.deform.dual_quaternion import dual_quaternion_skinning, transforms_to_dual_quaternions
from sculptjax.deform.fk import forward_kinematics, local_rotation_matrices, rigid_inverse
from sculptjax.deform.lbs import lbs
from sculptjax.deform.rig import RIG_TEMPLATES, auto_rig
from sculptjax.deform.skinning_weights import bbw_weights_igl, bone_heat_weights, bone_segments
from sculptjax.deform.rotations import (axis_angle_to_matrix, euler_to_matrix, fit_rotations,
                                        matrix_to_quaternion, quaternion_to_matrix, rotation_about_axis)

__all__ = ["ArapData", "ArapResult", "arap", "arap_energy", "arap_precompute", "arap_rotations",
           "RIG_TEMPLATES", "auto_rig",
           "arap_solve", "axis_angle_to_matrix", "euler_to_matrix", "fit_rotations",
           "matrix_to_quaternion", "quaternion_to_matrix", "rotation_about_axis",
           "dual_quaternion_skinning", "transforms_to_dual_quaternions", "forward_kinematics",
           "local_rotation_matrices", "rigid_inverse", "lbs", "bbw_weights_igl", "bone_heat_weights",
           "bone_segments", "cage_deform", "mean_value_coordinates", "ffd", "lattice_rest",
           "lattice_weights", "apply_transform", "axis_vector", "rotation_transform", "scale_transform",
           "surface_centroid", "translation_transform", "MOLDS", "carve", "mold_mesh", "to_manifold",
           "PRIMITIVES", "add_object", "merge_meshes", "primitive_mesh", "OPS", "EditOp", "EditResult",
           "EditSpec", "apply_edits", "load_edit_spec", "parse_edit_spec", "spec_camera", "write_edit_outputs",
           "EditParams", "edit_params", "EditProgram", "build_edit_program", "make_edit_fn",
           "ArapLayout", "arap_data_at", "arap_layout"]
