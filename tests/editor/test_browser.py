"""End to end in Debian's chromium (headless, Playwright with executable_path), on the editor as
`sculptjax editor` starts it (``commands.editor.start_editor``, in this process so the test can
read the view's camera): type a joint angle in the panel; click the mesh in the 3-D view to pick a
joint; drag that joint's rotation ring with the mouse; see the coarse render change; export; check
the export holds both rotations and that `sculptjax edit` on it gives the preview's vertices.

Skipped only off CI when chromium or playwright is missing; on CI (CI set) that is a failure.
The screenshot is kept under pytest's tmp dir and copied to $SCULPTJAX_EDITOR_SCREENSHOT if set.
"""

import io
import os
import shutil
import socket
import time

import numpy as np
import pytest
import yaml

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
WAIT_MS = 300_000  # a render or a pose refresh on a loaded 2-core machine
# drei's PivotControls ring colours (x, y, z), as viser draws its transform controls.
# The 3-D view's (look_at, position) during the test: the creature fills more of the canvas.
ZOOMED = ((0.0, 0.0, 0.05), (1.25, -1.45, 0.75))
RING_COLOURS = np.array([[255, 32, 96], [32, 223, 128], [32, 128, 255]], np.float64)


def _need_browser():
    try:
        import playwright.sync_api  # noqa: F401
        missing = None if os.path.exists(CHROMIUM) else f"{CHROMIUM} (apt-get install chromium)"
    except ImportError:
        missing = "the playwright package"
    if missing is not None:
        if os.environ.get("CI"):
            pytest.fail(f"the browser test needs {missing}; .ci/run installs it")
        pytest.skip(f"needs {missing}")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _until(predicate, what: str, timeout: float = WAIT_MS / 1000):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _panel_src(page) -> str:
    return page.evaluate("() => [...document.images].map(i => i.src).filter(s => s.startsWith('blob:'))[0] || ''")


class View:
    """The browser's 3-D view: its camera (as the client reports it) and the canvas on the page."""

    def __init__(self, client, box):
        self.R = _rotation(client.camera.wxyz)  # OpenCV camera to world: x right, y down, z forward
        self.t = np.asarray(client.camera.position, np.float64)
        self.box = box
        self.f = 0.5 * box["height"] / np.tan(0.5 * float(client.camera.fov))

    def pixel(self, X) -> np.ndarray:
        """Page coordinates (CSS px) of the world point X."""
        x, y, z = self.R.T @ (np.asarray(X, np.float64) - self.t)
        return np.array([self.box["x"] + 0.5 * self.box["width"] + self.f * x / z,
                         self.box["y"] + 0.5 * self.box["height"] + self.f * y / z])

    def ray(self, X):
        d = np.asarray(X, np.float64) - self.t
        return self.t, d / np.linalg.norm(d)


def _rotation(wxyz):
    from scipy.spatial.transform import Rotation

    w, x, y, z = np.asarray(wxyz, np.float64)
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def _pick_target(app, widgets, view):
    """A joint to click: on the mesh from this view, in the left part of the canvas (the panel
    floats on the right), clear of the other joints and of every gizmo."""
    from sculptjax.editor.picking import surface_point

    sk = app.current.result.skeleton
    P = np.asarray(sk.positions, np.float64)
    mesh = app.current.result.mesh
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    gizmos = [P[sk.index(app.state.selection.joint or sk.names[0])], widgets["carve_at"].value,
              widgets["add_at"].value]
    box, best = view.box, (0.0, None)
    for j, name in enumerate(sk.names):
        u = view.pixel(P[j])
        if not (box["x"] + 40 < u[0] < box["x"] + 0.55 * box["width"] and box["y"] + 40 < u[1] < box["y"] +
                box["height"] - 40):
            continue
        if min(np.linalg.norm(view.pixel(g) - u) for g in gizmos) < 110:
            continue
        o, d = view.ray(P[j])
        if surface_point(V, F, o, d) is None:
            continue
        w = P - o
        dist = np.linalg.norm(w - (w @ d)[:, None] * d, axis=1)
        clearance = np.delete(dist, j).min()
        if clearance > best[0]:
            best = (clearance, name)
    assert best[1] is not None and best[0] > 0.1, "no joint of the demo creature can be clicked cleanly"
    return best[1]


def _ring_pixel(page, centre) -> np.ndarray:
    """A pixel of the most visible rotation ring around ``centre`` (page px), from a screenshot."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"), np.float64)
    yy, xx = np.mgrid[:img.shape[0], :img.shape[1]]
    r = np.hypot(xx - centre[0], yy - centre[1])
    near = r < 120
    best = None
    for colour in RING_COLOURS:
        hit = near & (np.linalg.norm(img - colour, axis=-1) < 50)
        if best is None or hit.sum() > best.sum():
            best = hit
    assert best.sum() >= 10, "the rotation rings are not on the screenshot"
    radii = r[best]
    k = int(np.argmin(np.abs(radii - np.median(radii))))
    return np.array([xx[best][k], yy[best][k]], np.float64)


def _drag_around(page, centre, start, degrees: float, steps: int = 12) -> None:
    """Press at ``start`` and move on the circle about ``centre`` by ``degrees``, then release."""
    page.mouse.move(*start)
    page.wait_for_timeout(300)
    page.mouse.down()
    v = start - centre
    for k in range(1, steps + 1):
        a = np.radians(degrees * k / steps)
        rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        page.mouse.move(*(centre + rot @ v))
        page.wait_for_timeout(60)
    page.mouse.up()


def test_pick_joint_drag_gizmo_type_angle_render_changes_export_matches(demo_dir, demo_inputs, same_points,
                                                                         tmp_path, capsys):
    _need_browser()
    from playwright.sync_api import sync_playwright

    from sculptjax.cli import build_parser, main
    from sculptjax.commands.editor import start_editor
    from sculptjax.editor import events as ev
    from sculptjax.editor import initial_state, load_edit_text, preview, preview_vertices
    from sculptjax.io import load_mesh

    port, out = _free_port(), tmp_path / "export"
    args = build_parser().parse_args(["editor", str(demo_dir), "--port", str(port), "--out", str(out),
                                      "--size", "128"])
    session = start_editor(args)
    app, w = session.app, session.widgets
    assert not out.exists()  # made by the first Export, not at start
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1100, "height": 700})
            page.set_default_timeout(WAIT_MS)  # software WebGL on a loaded machine: seconds per frame
            page.goto(session.url)
            page.wait_for_selector("canvas", timeout=60_000)
            # software WebGL on a loaded machine draws a frame in seconds, so Playwright's wait for an
            # element to stand still between two frames can time out: panel clicks are forced
            _until(lambda: len(session.server.get_clients()) == 1, "the page to connect")
            client = next(iter(session.server.get_clients().values()))
            _until(lambda: np.allclose(client.camera.position, (2.3, -2.6, 1.1), atol=1e-3), "the view's camera")
            client.camera.look_at, client.camera.position = ZOOMED  # closer, as a user would zoom in
            _until(lambda: np.allclose(client.camera.position, ZOOMED[1], atol=1e-3), "the zoomed camera")
            page.wait_for_function("() => [...document.images].some(i => i.src.startsWith('blob:'))")
            page.get_by_label("joint", exact=True).wait_for(state="visible", timeout=WAIT_MS)

            # 1. type an angle
            before = _panel_src(page)
            page.get_by_label("joint", exact=True).click(force=True)
            page.get_by_role("option", name="left_shoulder", exact=True).click(force=True)
            field = page.get_by_label("rotate x (deg)")
            field.click(force=True)
            field.fill("65")
            field.press("Enter")
            page.wait_for_function("old => [...document.images].some(i => i.src.startsWith('blob:') && i.src !== old)",
                                   arg=before, timeout=WAIT_MS)
            page.get_by_text("1 edits").wait_for(timeout=30_000)

            # 2. click the mesh where a joint lies behind it: picking selects that joint
            boxes = [c.bounding_box() for c in page.locator("canvas").all()]
            view = View(client, max((b for b in boxes if b), key=lambda b: b["width"] * b["height"]))
            target = _pick_target(app, w, view)
            sk = app.current.result.skeleton
            centre = view.pixel(np.asarray(sk.positions)[sk.index(target)])
            page.mouse.click(*centre)
            _until(lambda: app.state.selection.joint == target and w["gizmos"]["joint"].frame[0] == target,
                   f"the click to select {target}")
            page.wait_for_timeout(1000)  # the rings move to the joint

            # 3. drag that joint's rotation ring
            gizmo = w["gizmos"]["joint"]
            posed_before, R0 = app.state, gizmo.frame[1].copy()
            before = _panel_src(page)
            _drag_around(page, centre, _ring_pixel(page, centre), 50.0)
            _until(lambda: any(e["op"] == "pose" and e["joint"] == target for e in app.state.doc.edits),
                   "the gizmo's pose edit")
            page.wait_for_function("old => [...document.images].some(i => i.src.startsWith('blob:') && i.src !== old)",
                                   arg=before, timeout=WAIT_MS)
            page.get_by_text("2 edits").wait_for(timeout=30_000)
            page.wait_for_timeout(1000)
            page.add_style_tag(content=".mantine-Notification-root { display: none }")  # "software WebGL"
            shot = tmp_path / "editor.png"
            page.screenshot(path=str(shot))
            if os.environ.get("SCULPTJAX_EDITOR_SCREENSHOT"):
                shutil.copy(shot, os.environ["SCULPTJAX_EDITOR_SCREENSHOT"])
            page.get_by_role("button", name="export").click(force=True)
            page.get_by_text("exported:").wait_for(timeout=60_000)
            browser.close()
    finally:
        session.server.stop()
    want = ev.rotate_joint_by_gizmo(posed_before, target, R0, _rotation(gizmo.dragged)).doc.edits
    spec = yaml.safe_load((out / "edit.yaml").read_text())
    assert spec["edits"][0] == {"op": "pose", "joint": "left_shoulder", "rotate_deg": [65.0, 0.0, 0.0]}
    assert [e["joint"] for e in spec["edits"]] == ["left_shoulder", target]
    np.testing.assert_allclose(spec["edits"][1]["rotate_deg"], want[-1]["rotate_deg"], atol=1e-9)
    angle = np.degrees(np.arccos(np.clip((np.trace(_rotation(gizmo.dragged) @ R0.T) - 1) / 2, -1, 1)))
    assert angle > 10.0, f"the drag turned the ring by {angle:.1f} degrees only"
    rc = main(["edit", str(demo_inputs.mesh_path), str(out / "edit.yaml"), "--skeleton", str(out / "skeleton.json"),
               "--out", str(tmp_path / "edit"), "--size", "32"])
    assert rc == 0, capsys.readouterr().err
    state = load_edit_text(initial_state(demo_inputs.mesh, demo_inputs.skeleton), (out / "edit.yaml").read_text())
    want_v = preview_vertices(preview(state, 32, with_render=False))
    got = np.asarray(load_mesh(tmp_path / "edit" / "edited.glb").vertices)
    same_points(got, want_v, 1e-5)
