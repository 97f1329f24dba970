"""Mesh operators: cotangent Laplacian, mass matrix, normals, adjacency, Chamfer distance."""

from sculptjax.geometry.adjacency import (boundary_edges, is_edge_manifold_closed, unique_edges,
                                          vertex_adjacency)
from sculptjax.geometry.chamfer import ChamferDistance, chamfer_distance
from sculptjax.geometry.cotangent_laplacian import (cotangent_laplacian, cotangent_laplacian_scipy,
                                                    cotangent_weights, cotangent_weights_numpy,
                                                    laplacian_apply, laplacian_from_weights_scipy)
from sculptjax.geometry.mass_matrix import face_areas, mass_matrix, voronoi_mass_numpy
from sculptjax.geometry.normals import face_normals, vertex_normals

__all__ = ["ChamferDistance", "chamfer_distance", "boundary_edges", "is_edge_manifold_closed", "unique_edges", "vertex_adjacency",
           "cotangent_laplacian", "cotangent_laplacian_scipy", "cotangent_weights", "cotangent_weights_numpy",
           "laplacian_apply", "laplacian_from_weights_scipy", "face_areas", "mass_matrix", "voronoi_mass_numpy", "face_normals", "vertex_normals"]
