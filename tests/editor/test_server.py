"""The editor's viser server without a browser: a websocket client speaking viser's own messages
drives the gizmos and clicks as the page does; the Origin rule and the path rule of the panel."""

import threading
import time

import msgspec
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sculptjax.editor import EditorApp, initial_state
from sculptjax.editor import events as ev
from sculptjax.editor.origin import editor_origins, normalise_origin, origin_allowed, start_checked_server
from sculptjax.editor.paths import panel_roots
from sculptjax.editor.scene_view import rotation_wxyz
from sculptjax.errors import InputError

viser = pytest.importorskip("viser")
from viser import _messages as vm  # noqa: E402
from websockets.exceptions import InvalidStatus  # noqa: E402
from websockets.sync.client import connect  # noqa: E402

WAIT_S = 300  # a pose refresh on a loaded 2-core machine


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Wire:
    """A websocket client of the editor that sends viser's client messages and drains the rest."""

    def __init__(self, port: int, origin=None):
        self.ws = connect(f"ws://127.0.0.1:{port}", origin=origin, max_size=None,
                          subprotocols=[f"viser-v{viser.__version__}"])
        threading.Thread(target=self._drain, daemon=True).start()
        self.send(vm.ViewerCameraMessage(wxyz=(1.0, 0.0, 0.0, 0.0), position=(3.0, 0.0, 0.0), fov=1.0, near=0.01,
                                         far=100.0, image_height=400, image_width=400, look_at=(0.0, 0.0, 0.0),
                                         up_direction=(0.0, 0.0, 1.0)))

    def _drain(self):
        try:
            for _ in self.ws:
                pass
        except Exception:
            pass

    def send(self, message) -> None:
        self.ws.send(msgspec.msgpack.encode(message.as_serializable_dict()))

    def close(self):
        self.ws.close()


def _until(predicate, what: str, timeout: float = WAIT_S):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(scope="module")
def ui(demo_inputs, tmp_path_factory):
    from sculptjax.deform import auto_rig
    from sculptjax.editor.ui import build_ui

    out = tmp_path_factory.mktemp("server_out") / "export"
    app = EditorApp(initial_state(demo_inputs.mesh, demo_inputs.skeleton, source="demo"), out, size=32)
    port = _free_port()
    refused = []
    server = start_checked_server("127.0.0.1", port, editor_origins("127.0.0.1", port), refused.append)
    w = build_ui(server, app, auto_rig, panel_roots(demo_inputs.mesh_path, out))
    yield app, w, port, refused, out
    server.stop()


def test_joint_gizmo_release_poses_the_joint_grabbed_not_the_one_selected_since(ui):
    app, w, port, _, _ = ui
    gizmo = w["gizmos"]["joint"]
    app.dispatch(ev.select_joint, "left_shoulder")
    name, R0, centre = gizmo.frame
    assert name == "left_shoulder"
    R1 = Rotation.from_euler("x", 35.0, degrees=True).as_matrix() @ R0
    before = app.state
    wire = Wire(port)
    try:
        wire.send(vm.TransformControlsDragStartMessage(name="/joint_gizmo"))
        wire.send(vm.TransformControlsUpdateMessage(name="/joint_gizmo", wxyz=tuple(rotation_wxyz(R1)),
                                                    position=tuple(centre)))
        _until(lambda: gizmo.dragged is not None and np.allclose(gizmo.dragged, rotation_wxyz(R1)), "the drag")
        app.dispatch(ev.select_joint, "head")  # during the drag: the release must still pose the shoulder
        assert gizmo.frame[0] == "head"
        wire.send(vm.TransformControlsDragEndMessage(name="/joint_gizmo"))
        _until(lambda: len(app.state.doc.edits) == len(before.doc.edits) + 1, "the pose edit")
    finally:
        wire.close()
    want = ev.rotate_joint_by_gizmo(before, "left_shoulder", R0, R1).doc.edits[-1]
    got = app.state.doc.edits[-1]
    assert got["op"] == "pose" and got["joint"] == "left_shoulder"
    np.testing.assert_allclose(got["rotate_deg"], want["rotate_deg"], atol=1e-9)
    assert np.abs(np.asarray(got["rotate_deg"])).max() > 10.0


def test_click_moves_the_mold_gizmo_and_a_drag_starts_from_there(ui):
    app, w, port, _, _ = ui
    w["mode"].value = "carve at"
    mold = w["gizmos"]["carve at"]
    origin, direction = (3.0, 0.0, 0.0), (-1.0, 0.0, 0.0)  # straight at the creature's belly
    from sculptjax.editor.picking import surface_point

    mesh = app.current.result.mesh
    p = surface_point(np.asarray(mesh.vertices), np.asarray(mesh.faces), origin, direction)
    assert p is not None
    wire = Wire(port)
    try:
        _until(lambda: len(w["server"].get_clients()) > 0, "the client")
        wire.send(vm.SceneNodeClickMessage(name="/mesh", instance_index=None, ray_origin=origin,
                                           ray_direction=direction, screen_pos=(0.5, 0.5), modifier=None))
        _until(lambda: np.allclose(w["carve_at"].value, p, atol=1e-6), "the click")
        np.testing.assert_allclose(mold.handle.position, p, atol=1e-6)
        moved = tuple(float(x) for x in np.asarray(p) + [0.0, 0.05, 0.02])
        wire.send(vm.TransformControlsDragStartMessage(name="/mold_gizmo"))
        wire.send(vm.TransformControlsUpdateMessage(name="/mold_gizmo", wxyz=(1.0, 0.0, 0.0, 0.0), position=moved))
        wire.send(vm.TransformControlsDragEndMessage(name="/mold_gizmo"))
        _until(lambda: np.allclose(w["carve_at"].value, moved, atol=1e-6), "the mold drag")
    finally:
        wire.close()


def test_handle_gizmo_refuses_a_drag_whose_region_changed_meanwhile(ui):
    app, w, port, _, _ = ui
    gizmo = w["gizmos"]["handle"]
    app.dispatch(ev.set_drag_handle, [0.0, 0.0, 0.64], 0.06)
    n = len(app.state.doc.edits)
    wire = Wire(port)
    try:
        wire.send(vm.TransformControlsDragStartMessage(name="/handle_gizmo"))
        wire.send(vm.TransformControlsUpdateMessage(name="/handle_gizmo", wxyz=(1.0, 0.0, 0.0, 0.0),
                                                    position=(0.0, 0.1, 0.64)))
        _until(lambda: gizmo.grab is not None and np.allclose(gizmo.dragged, [0.0, 0.1, 0.64]), "the drag")
        app.dispatch(ev.set_drag_handle, [0.1, 0.0, 0.3], 0.06)
        wire.send(vm.TransformControlsDragEndMessage(name="/handle_gizmo"))
        _until(lambda: app.state.error is not None, "the refusal")
    finally:
        wire.close()
    assert "changed while the gizmo was dragged" in app.state.error and len(app.state.doc.edits) == n
    np.testing.assert_allclose(gizmo.handle.position, [0.1, 0.0, 0.3], atol=1e-9)
    app.dispatch(ev.clear_drag_regions)


@pytest.mark.parametrize("origin", [None, "own", "http://localhost:{port}", "http://[::1]:{port}"])
def test_the_editors_own_page_and_scripts_connect(ui, origin):
    _, _, port, _, _ = ui
    o = None if origin is None else (f"http://127.0.0.1:{port}" if origin == "own" else origin.format(port=port))
    wire = Wire(port, origin=o)
    assert wire.ws.subprotocol == f"viser-v{viser.__version__}"
    wire.close()


@pytest.mark.parametrize("origin", ["http://evil.example", "null", "http://127.0.0.1:{other}",
                                    "https://127.0.0.1:{port}", "http://127.0.0.1.evil.example:{port}"])
def test_a_foreign_page_is_refused_at_the_handshake(ui, origin):
    _, _, port, refused, _ = ui
    o = origin.format(port=port, other=port + 1)
    with pytest.raises(InvalidStatus) as info:
        Wire(port, origin=o)
    assert info.value.response.status_code == 403 and refused[-1] == o


def test_origin_rule_by_value():
    allowed = editor_origins("192.168.1.4", 8080, ["https://Lab.Example:443/"])
    assert allowed == {"http://127.0.0.1:8080", "http://localhost:8080", "http://[::1]:8080",
                       "http://192.168.1.4:8080", "https://lab.example"}
    assert origin_allowed([], allowed) and origin_allowed(["http://LOCALHOST:8080"], allowed)
    assert not origin_allowed(["http://localhost:8080", "http://localhost:8080"], allowed)  # two headers
    assert not origin_allowed(["http://localhost:8081"], allowed) and not origin_allowed(["null"], allowed)
    assert normalise_origin("http://x.org:80") == "http://x.org"
    for bad in ["x.org:8080", "http://x.org/path", "ftp://x.org", "http://x.org:99999"]:
        with pytest.raises(InputError, match="--allow-origin"):
            normalise_origin(bad)


# ------------------------------------------------------------------------------- path rule
def test_panel_reads_only_under_its_roots_and_reports_read_errors(ui, tmp_path, monkeypatch):
    from sculptjax.editor.ui import load_panel_file

    app, w, _, _, out = ui
    outside = tmp_path / "secret.yaml"
    outside.write_text("edits:\n  - {op: rotate, degrees: 5}\n")
    doc = app.state.doc
    load_panel_file(app, str(outside), w["roots"])
    assert "lies outside the folders" in app.state.error and str(outside) in app.state.error
    assert "rotate" not in app.state.error and app.state.doc is doc  # nothing of the file is echoed
    inside = w["roots"][0]
    (inside / "photo.yaml").write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff")
    load_panel_file(app, str(inside / "photo.yaml"), w["roots"])
    assert "is not UTF-8 text" in app.state.error and app.state.doc is doc
    load_panel_file(app, str(inside), w["roots"])
    assert "is a folder" in app.state.error
    (inside / "cup.yaml").write_text(f"edits:\n  - {{op: add, mesh: {tmp_path / 'cup.obj'}}}\n")
    load_panel_file(app, str(inside / "cup.yaml"), w["roots"])
    assert "edit 0 (add): mesh file" in app.state.error and "lies outside" in app.state.error
    (inside / "zero.yaml").write_text("edits:\n  - {op: rotate, degrees: 5}\n  - {op: scale, factor: 0}\n")
    load_panel_file(app, str(inside / "zero.yaml"), w["roots"])
    assert f"{inside / 'zero.yaml'}:3" in app.state.error and app.state.doc is doc

    def no_permission(*args, **kwargs):
        raise PermissionError(13, "Permission denied")
    import sculptjax.editor.inputs as inputs

    (inside / "locked.yaml").write_text("edits: []\n")
    monkeypatch.setattr(inputs, "open", no_permission, raising=False)
    load_panel_file(app, str(inside / "locked.yaml"), w["roots"])
    assert "cannot read edit spec" in app.state.error and "Permission denied" in app.state.error
    assert not out.exists()  # nothing exported, so no output folder
