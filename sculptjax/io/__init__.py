"""File I/O: images, EXR depth, meshes, weight files. Every writer is atomic."""

from sculptjax.io.atomic import (atomic_output_set, atomic_path, check_output_dir, ensure_writable_dir,
                                 relocate_paths, remove_stale_temporaries)
from sculptjax.io.depth import load_depth_exr, save_depth_exr
from sculptjax.io.images import load_image, load_mask, load_masked_image, save_image, to_uint8
from sculptjax.io.meshes import load_mesh, mesh_to_trimesh, save_mesh, trimesh_to_mesh
from sculptjax.io.weights import (check_finite_weights, find_safetensors, hf_cache_dir, load_safetensors,
                                  load_weights, resolve_model_dir, save_safetensors)

__all__ = ["atomic_path", "atomic_output_set", "check_output_dir", "ensure_writable_dir",
           "relocate_paths", "remove_stale_temporaries", "load_depth_exr", "save_depth_exr", "load_image",
           "load_mask", "load_masked_image", "save_image", "to_uint8", "load_mesh", "save_mesh", "mesh_to_trimesh",
           "trimesh_to_mesh", "load_safetensors", "load_weights", "resolve_model_dir", "hf_cache_dir",
           "check_finite_weights", "find_safetensors",
           "save_safetensors"]
