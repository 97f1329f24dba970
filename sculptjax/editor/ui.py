"""The viser layer: panel widgets and 3-D view mapped onto ``EditorApp.dispatch`` events, and the
state mapped back onto the scene and the coarse-render panel. No editing logic lives here."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from sculptjax.deform.carve import MOLDS
from sculptjax.deform.compose import PRIMITIVES
from sculptjax.editor import events as ev
from sculptjax.editor import scene_view
from sculptjax.editor.app import EditorApp
from sculptjax.editor.gizmos import EditWorker, HandleGizmo, JointGizmo, PointGizmo
from sculptjax.editor.paths import read_panel_text
from sculptjax.editor.picking import interior_point, nearest_joint, surface_point
from sculptjax.editor.preview import Preview
from sculptjax.editor.state import EditorState
from sculptjax.errors import InputError

__all__ = ["build_ui", "load_panel_file", "CLICK_MODES"]

CLICK_MODES = ("select joint", "add joint", "drag handle", "drag fixed", "carve at", "add object at")
# Where the 3-D view starts: the creature and the photo camera both in sight.
VIEW_POSITION, VIEW_TARGET = (2.3, -2.6, 1.1), (0.7, 0.0, -0.1)


def _from_user(fn: Callable[[], None]) -> Callable:
    """A widget callback that ignores the updates this layer makes itself (they have no client)."""
    def callback(event) -> None:
        if event.client is not None:
            fn()
    return callback


def _pose_panel(server, app: EditorApp, w: dict) -> None:
    gui = server.gui
    with gui.add_folder("Pose"):
        names = list(app.state.doc.skeleton.names) if app.state.doc.skeleton is not None else ["(no skeleton)"]
        w["joint"] = gui.add_dropdown("joint", names, initial_value=names[0])
        w["deg"] = [gui.add_number(f"rotate {a} (deg)", 0.0, step=0.1) for a in "xyz"]
        w["joint"].on_update(_from_user(lambda: app.dispatch(ev.select_joint, w["joint"].value)))

        @_from_user
        def set_angle():
            app.dispatch(ev.set_joint_rotation, w["joint"].value, [float(n.value) for n in w["deg"]])
        for n in w["deg"]:
            n.on_update(set_angle)


def _rig_panel(server, app: EditorApp, w: dict, rig_fn: Callable) -> None:
    gui = server.gui
    with gui.add_folder("Rig", expand_by_default=False):
        template = gui.add_dropdown("rig template", ["generic names", "humanoid", "quadruped"],
                                    initial_value="humanoid")
        gui.add_button("auto-rig").on_click(lambda _: app.dispatch(
            ev.rig, lambda mesh: rig_fn(mesh, None if template.value == "generic names" else template.value)))
        w["joint_pos"] = gui.add_vector3("joint position", (0.0, 0.0, 0.0), step=0.001)
        gui.add_button("move joint").on_click(
            lambda _: app.dispatch(ev.edit_skeleton, "move_joint", w["joint"].value, w["joint_pos"].value))
        gui.add_button("delete joint").on_click(
            lambda _: app.dispatch(ev.edit_skeleton, "delete_joint", w["joint"].value))
        w["new_parent"] = gui.add_text("reparent to (empty: root)", "")
        gui.add_button("reparent joint").on_click(
            lambda _: app.dispatch(ev.edit_skeleton, "reparent_joint", w["joint"].value,
                                   w["new_parent"].value.strip() or None))
        gui.add_button("mirror left -> right").on_click(
            lambda _: app.dispatch(ev.edit_skeleton, "mirror_joints", "left"))


def _drag_panel(server, app: EditorApp, w: dict) -> None:
    gui = server.gui
    with gui.add_folder("Drag (ARAP)", expand_by_default=False):
        w["radius"] = gui.add_number("region radius", 0.06, min=0.001, step=0.005)
        w["drag_by"] = gui.add_vector3("move handle by", (0.0, 0.0, 0.0), step=0.005)
        gui.add_button("apply drag").on_click(lambda _: app.dispatch(ev.drag_handle_by, w["drag_by"].value))
        gui.add_button("clear regions").on_click(lambda _: app.dispatch(ev.clear_drag_regions))


def _builtin(app: EditorApp, value: str, names: Sequence[str], what: str, event: Callable, *args) -> None:
    """Dispatch ``event`` for a dropdown's value, which must be one of ``names`` (a page cannot
    slip a file path in as a primitive or mold name)."""
    if value not in names:
        app.dispatch(ev.report_error, f"unknown {what} {value!r}; choose one of {', '.join(names)}")
        return
    app.dispatch(event, value, *args)


def _object_panel(server, app: EditorApp, w: dict) -> None:
    gui = server.gui
    with gui.add_folder("Object", expand_by_default=False):
        frame = gui.add_dropdown("frame", ["world", "camera"], initial_value="world")
        axis = gui.add_dropdown("axis", ["x", "y", "z"], initial_value="z")
        deg = gui.add_number("degrees", 0.0, step=0.1)
        gui.add_button("rotate").on_click(lambda _: app.dispatch(ev.rotate_object, axis.value, deg.value, frame.value))
        by = gui.add_vector3("translate by", (0.0, 0.0, 0.0), step=0.001)
        gui.add_button("translate").on_click(lambda _: app.dispatch(ev.translate_object, by.value, frame.value))
        factor = gui.add_number("scale factor", 1.0, min=1e-3, step=0.01)
        gui.add_button("scale").on_click(lambda _: app.dispatch(ev.scale_object, factor.value))
    with gui.add_folder("Carve", expand_by_default=False):
        mold = gui.add_dropdown("mold", list(MOLDS), initial_value=MOLDS[0])
        w["carve_at"] = gui.add_vector3("mold at", (0.15, 0.0, 0.05), step=0.001)
        size = gui.add_number("mold size", 0.08, min=1e-3, step=0.005)
        depth = gui.add_number("mold depth", 0.14, min=1e-3, step=0.005)
        gui.add_button("carve").on_click(lambda _: _builtin(
            app, mold.value, MOLDS, "mold", ev.carve_mold, w["carve_at"].value, size.value, depth.value))
    with gui.add_folder("Add object", expand_by_default=False):
        prim = gui.add_dropdown("primitive", list(PRIMITIVES), initial_value=PRIMITIVES[0])
        w["add_at"] = gui.add_vector3("place at", (0.25, 0.3, -0.45), step=0.001)
        psize = gui.add_number("object size", 0.1, min=1e-3, step=0.005)
        gui.add_button("add object").on_click(lambda _: _builtin(
            app, prim.value, PRIMITIVES, "primitive", ev.add_primitive, psize.value, w["add_at"].value))


def _camera_panel(server, app: EditorApp) -> None:
    gui = server.gui
    with gui.add_folder("Photo camera", expand_by_default=False):
        cam = app.state.doc.camera_dict
        fields = {k: gui.add_number(f"{k}", float(v), step=0.1) for k, v in cam.items()}
        gui.add_button("set camera").on_click(
            lambda _: app.dispatch(ev.set_camera, **{k: float(f.value) for k, f in fields.items()}))


def _file_panel(server, app: EditorApp, w: dict, roots: Sequence[Path]) -> None:
    gui = server.gui
    with gui.add_folder("Edits"):
        w["edits"] = gui.add_markdown("")
        gui.add_button("undo").on_click(lambda _: app.dispatch(ev.undo))
        gui.add_button("redo").on_click(lambda _: app.dispatch(ev.redo))
        w["remove"] = gui.add_number("edit to remove", 0, min=0, step=1)
        gui.add_button("remove edit").on_click(lambda _: app.dispatch(ev.remove_edit, int(w["remove"].value)))
        w["load_path"] = gui.add_text("edit YAML to load", "")
        gui.add_button("load").on_click(lambda _: load_panel_file(app, w["load_path"].value, roots))
        gui.add_button("export").on_click(lambda _: _export(app, w))
        w["exported"] = gui.add_markdown("")


def load_panel_file(app: EditorApp, text: str, roots: Sequence[Path]) -> None:
    """The *load* button: read the edit YAML typed in the panel under the path rule
    (``editor/paths.py``) and load it; every refusal goes to the status line."""
    try:
        path, body = read_panel_text(text, roots)
    except InputError as e:
        app.dispatch(ev.report_error, str(e))
        return
    app.dispatch(ev.load_edit_file, body, str(path), path.parent, roots)


def _export(app: EditorApp, w: dict) -> None:
    files = app.export()
    if files is not None:
        w["exported"].content = "exported: " + ", ".join(f"`{v}`" for v in files.values())


def _click_handler(app: EditorApp, w: dict, mode, points: dict) -> Callable:
    def on_click(event) -> None:
        o, d = np.asarray(event.ray_origin, np.float64), np.asarray(event.ray_direction, np.float64)
        mesh = app.current.result.mesh
        V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces)
        m = mode.value
        if m == "select joint":
            sk = app.current.result.skeleton
            if sk is not None:
                name = nearest_joint(np.asarray(sk.positions), sk.names, o, d, max_distance=0.08)
                if name is not None:
                    app.dispatch(ev.select_joint, name)
            return
        if m == "add joint":
            p = interior_point(V, F, o, d)
            if p is not None:
                parent = w["joint"].value if app.state.doc.skeleton is not None else None
                app.dispatch(ev.edit_skeleton, "add_joint", parent, p)
            return
        p = surface_point(V, F, o, d)
        if p is None:
            return
        if m == "drag handle":
            app.dispatch(ev.set_drag_handle, p, w["radius"].value)
        elif m == "drag fixed":
            app.dispatch(ev.add_fixed_region, p, w["radius"].value)
        elif m in points:
            points[m].move_to(p)
    return on_click


def _status_text(state: EditorState, app: EditorApp) -> str:
    lines = [f"**{state.source}** · {len(state.doc.edits)} edits · render {app.renders}"]
    if state.error:
        lines.append(f"\n**error:** {state.error}")
    return "\n".join(lines)


def _edit_list(state: EditorState) -> str:
    if not state.doc.edits:
        return "_no edits yet_"
    return "\n".join(f"{i}. `{e}`" for i, e in enumerate(state.doc.edits))


def build_ui(server, app: EditorApp, rig_fn: Callable, roots: Sequence[Path]) -> dict:
    """Create the panel and the scene on ``server`` and subscribe them to ``app``; ``rig_fn(mesh,
    template)`` is the auto-rig button's rig (``sculptjax.deform.auto_rig``); ``roots``: the
    folders a path typed in the panel may lie under (``paths.panel_roots``)."""
    server.scene.set_up_direction("+z")
    server.scene.add_light_ambient("/ambient", intensity=1.5)  # albedo textures read as in the render
    w: dict = {}
    gui = server.gui
    w["render"] = gui.add_image(app.current.panel, label="coarse render: RGB | control depth", format="jpeg")
    w["status"] = gui.add_markdown("")
    show = gui.add_checkbox("show mesh (hide it to see the skeleton)", True)
    show.on_update(lambda _: setattr(w["mesh"], "visible", show.value) if "mesh" in w else None)
    mode = gui.add_dropdown("click mode", list(CLICK_MODES), initial_value=CLICK_MODES[0])
    w.update(server=server, mode=mode, roots=tuple(roots))
    _pose_panel(server, app, w)
    _rig_panel(server, app, w, rig_fn)
    _drag_panel(server, app, w)
    _object_panel(server, app, w)
    _camera_panel(server, app)
    _file_panel(server, app, w, roots)
    worker = EditWorker(app)
    points = {"carve at": PointGizmo(server, "/mold_gizmo", w["carve_at"]),
              "add object at": PointGizmo(server, "/add_gizmo", w["add_at"])}
    on_mesh_click = _click_handler(app, w, mode, points)
    joint_gizmo = JointGizmo(server, app, w["joint"], worker)
    handle_gizmo = HandleGizmo(server, app, worker)
    w["gizmos"] = {"joint": joint_gizmo, "handle": handle_gizmo, **points}

    def redraw(state: EditorState, pv: Preview, changed: bool) -> None:
        w["status"].content = _status_text(state, app)
        w["edits"].content = _edit_list(state)
        if changed or "drawn" not in w:
            w["drawn"] = True
            w["render"].image = pv.panel
            w["mesh"] = scene_view.draw_mesh(server, pv.result.mesh, on_mesh_click)
            w["mesh"].visible = show.value
            scene_view.draw_frustum(server, pv.camera)
        _sync_joint_widgets(server, state, pv, w)
        scene_view.draw_skeleton(server, pv.result.skeleton, state.selection.joint,
                                 lambda name: app.dispatch(ev.select_joint, name))
        joint_gizmo.place(state, pv)
        handle_gizmo.place(state)

    app.on_change(redraw)

    @server.on_client_connect
    def _(client) -> None:
        client.camera.up_direction = (0.0, 0.0, 1.0)
        client.camera.position = VIEW_POSITION
        client.camera.look_at = VIEW_TARGET
        print(f"sculptjax editor: browser {client.client_id} connected", flush=True)
    scene_view.draw_grid(server, float(np.asarray(app.state.mesh.vertices)[:, 2].min()))
    redraw(app.state, app.current, True)
    return w


def _sync_joint_widgets(server, state: EditorState, pv: Preview, w: dict) -> None:
    sk = state.doc.skeleton
    names = list(sk.names) if sk is not None else ["(no skeleton)"]
    if tuple(w["joint"].options) != tuple(names):
        w["joint"].options = names
    if state.selection.joint is not None and w["joint"].value != state.selection.joint:
        w["joint"].value = state.selection.joint
    if sk is not None and w["joint"].value in sk.names:
        deg = ev.joint_rotation(state.doc, w["joint"].value)
        for n, v in zip(w["deg"], deg):
            if abs(float(n.value) - v) > 1e-9:
                n.value = float(v)
        w["joint_pos"].value = tuple(float(x) for x in np.asarray(sk.positions)[sk.index(w["joint"].value)])
