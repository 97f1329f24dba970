"""Mesh operators: cotangent Laplacian, mass matrix, normals, adjacency."""

from sculptjax.geometry.adjacency import (boundary_edges, is_edge_manifold_closed, unique_edges,
                                          vertex_adjacency)
from sculptjax.geometry.cotangent_laplacian import (cotangent_laplacian, cotangent_laplacian_scipy,
                                                    cotangent_weights, laplacian_apply)
from sculptjax.geometry.mass_matrix import face_areas, mass_matrix
from sculptjax.geometry.normals import face_normals, vertex_normals

__all__ = ["boundary_edges", "is_edge_manifold_closed", "unique_edges", "vertex_adjacency",
           "cotangent_laplacian", "cotangent_laplacian_scipy", "cotangent_weights", "laplacian_apply",
           "face_areas", "mass_matrix", "face_normals", "vertex_normals"]
