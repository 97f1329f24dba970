"""An edit spec as a pure function of its numbers: ``make_edit_fn(spec, mesh)(params) -> Mesh``.

``build_edit_program`` walks the spec once on the host, at the spec's own numbers: every op's
builder (``edit_ops``, ``edit_deform_ops``) checks it, fixes what is static (``edit_params``'s
docstring lists it) and returns a traced step. The program then runs those steps on any params
pytree of ``edit_params(spec)``'s structure and shapes: jit compiles it once per spec structure
and mesh size, ``vmap`` batches it over a leading axis of the params, ``grad`` differentiates it
(ARAP drags by the implicit adjoint of their fixed point). The walk's own result is
``apply_edits``' result: the same steps on ``edit_params(spec)``, executed eagerly.

The program computes in the mesh's vertex dtype (float32, or float64 for a mesh built with
float64 vertices under ``jax_enable_x64``); params are cast to it.
"""

from __future__ import annotations

from typing import List, Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from sculptjax.core.camera import Camera
from sculptjax.core.mesh import Mesh
from sculptjax.core.scene import SceneObject
from sculptjax.core.skeleton import Skeleton
from sculptjax.deform.edit_deform_ops import DEFORM_BUILDERS
from sculptjax.deform.edit_ops import RIGID_BUILDERS, BuildContext, EditState, Step
from sculptjax.deform.edit_params import EditParams, edit_params, op_params, static_prefix
from sculptjax.deform.edit_spec import EditResult, EditSpec, spec_camera
from sculptjax.deform.rigid import apply_transform
from sculptjax.errors import ConfigError, InputError, SculptError

__all__ = ["EditProgram", "build_edit_program", "make_edit_fn"]

BUILDERS = {**RIGID_BUILDERS, **DEFORM_BUILDERS}


def _groups(spec: EditSpec) -> List[Tuple[int, int]]:
    """Op ranges applied as one step: consecutive pose ops form one pose (one set of weights)."""
    out, i = [], 0
    while i < len(spec.ops):
        j = i + 1
        if spec.ops[i].op == "pose":
            while j < len(spec.ops) and spec.ops[j].op == "pose":
                j += 1
        out.append((i, j))
        i = j
    return out


class EditProgram:
    """A spec compiled against one mesh (from ``build_edit_program``).

    ``mesh(params)``: the edited objects merged into one world-space Mesh (faces, UVs and packed
    texture fixed, vertices traced); ``objects(params)``: the edited SceneObjects (meshes in
    object space, traced 4x4 transforms); ``skeleton(params)``: the moved skeleton or None;
    ``state(params)``: the raw ``EditState`` and each step's info. ``reference``: the result at
    the spec's own numbers (what ``apply_edits`` returns). All pure in ``params``.
    """

    def __init__(self, spec: EditSpec, steps, start_state: EditState, ctx: BuildContext, reference: EditResult):
        self.spec = spec
        self.steps: Tuple[Tuple[Step, int, int], ...] = tuple(steps)
        self.start_state = start_state
        self.meshes: Tuple[Mesh, ...] = tuple(ctx.meshes)
        self.names: Tuple[str, ...] = tuple(ctx.names)
        self.skeleton_template: Optional[Skeleton] = ctx.skeleton
        self.dtype = ctx.dtype
        self.reference = reference
        self.params = edit_params(spec, dtype=ctx.dtype)
        self._structure = jax.tree_util.tree_structure(self.params)
        self.merged_template = self._merged_template()

    def _checked(self, params) -> EditParams:
        if jax.tree_util.tree_structure(params) != self._structure:
            raise InputError(f"edit params must have the structure of edit_params(spec): {self._structure}; "
                             f"got {jax.tree_util.tree_structure(params)}")
        for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(self.params), jax.tree_util.tree_leaves(params)):
            if jnp.shape(b) != a.shape:
                raise InputError(f"edit param {jax.tree_util.keystr(path)} must have shape {a.shape} "
                                 f"(add batch axes with jax.vmap), got {jnp.shape(b)}")
        return jax.tree_util.tree_map(lambda x: jnp.asarray(x, self.dtype), params)

    def state(self, params: EditParams) -> Tuple[EditState, Tuple[dict, ...]]:
        """The final EditState and the info dict of every traced step."""
        params = self._checked(params)
        st, infos = self.start_state, []
        for step, i0, i1 in self.steps:
            st, info = step.apply(st, params[i0:i1])
            infos.append(info)
        return st, tuple(infos)

    def objects(self, params: EditParams) -> Tuple[SceneObject, ...]:
        st, _ = self.state(params)
        return tuple(SceneObject(m.replace(vertices=v), T, n)
                     for m, v, T, n in zip(self.meshes, st.vertices, st.transforms, self.names))

    def skeleton(self, params: EditParams) -> Optional[Skeleton]:
        st, _ = self.state(params)
        sk = self.skeleton_template
        return None if sk is None else Skeleton(st.joints, sk.names, sk.parents)

    def _merged_template(self) -> Mesh:
        """Faces, UVs and texture atlas of the merged mesh (host, once, when built)."""
        from sculptjax.deform.compose import merge_meshes

        return merge_meshes(self.reference.objects)

    def mesh(self, params: EditParams) -> Mesh:
        st, _ = self.state(params)
        world = [apply_transform(v, T) for v, T in zip(st.vertices, st.transforms)]
        return self.merged_template.replace(vertices=jnp.concatenate(world, 0))


def _build_step(ctx: BuildContext, ops, st: EditState, prm):
    """One op group's step, and the state and log line it gives at the spec's numbers."""
    try:
        step = BUILDERS[ops[0].op](ctx, ops, st)
        st, info = step.apply(st, prm)
        return step, st, step.log(info)
    except ConfigError:
        raise
    except SculptError as e:
        raise ops[0].error(str(e)) from None


def build_edit_program(spec: EditSpec, mesh: Mesh, *, skeleton: Optional[Skeleton] = None,
                       camera: Optional[Camera] = None) -> EditProgram:
    """Check ``spec`` against ``mesh`` (errors name the spec line), fix its static parts and apply
    it once at its own numbers; ``camera`` (default ``spec_camera(spec, 64)``) orients
    camera-frame ops. Returns the ``EditProgram``."""
    dtype = mesh.vertices.dtype
    cam = camera if camera is not None else spec_camera(spec, 64)
    ctx = BuildContext([mesh], ["main"], skeleton, cam, spec.base_dir, dtype)
    joints = None if skeleton is None else jnp.asarray(skeleton.rest_transforms, dtype)
    st = EditState((mesh.vertices,), (jnp.eye(4, dtype=dtype),), joints)
    n_static = static_prefix(spec)
    steps, log, start = [], [], st
    for i0, i1 in _groups(spec):
        prm = tuple(op_params(op, dtype) for op in spec.ops[i0:i1])
        step, st, line = _build_step(ctx, spec.ops[i0:i1], st, prm)
        log.append(line)
        if i0 >= n_static:
            steps.append((step, i0, i1))
        else:
            start = st
    objects = tuple(SceneObject(m.replace(vertices=jnp.asarray(v, jnp.float32)), jnp.asarray(T, jnp.float32), n)
                    for m, v, T, n in zip(ctx.meshes, st.vertices, st.transforms, ctx.names))
    sk = None if skeleton is None else Skeleton.create(skeleton.names, skeleton.parents,
                                                        rest_transforms=np.asarray(st.joints, np.float32))
    return EditProgram(spec, steps, start, ctx, EditResult(objects, sk, log))


def make_edit_fn(spec: EditSpec, mesh: Mesh, *, skeleton: Optional[Skeleton] = None,
                 camera: Optional[Camera] = None):
    """A pure function ``params -> Mesh``: ``spec`` applied to ``mesh`` with the numbers ``params``
    (a pytree like ``edit_params(spec)``), all objects merged in world space. jit it once and
    call it with other numbers without recompiling; vmap it over a sweep; grad through it."""
    return build_edit_program(spec, mesh, skeleton=skeleton, camera=camera).mesh
