"""End to end in Debian's chromium (headless, Playwright with executable_path): type a joint angle
in the panel, see the coarse render change, export, and check `sculptjax edit` on the export.

Skipped only off CI when chromium or playwright is missing; on CI (CI set) that is a failure.
The screenshot is kept under pytest's tmp dir and copied to $SCULPTJAX_EDITOR_SCREENSHOT if set.
"""

import os
import queue
import shutil
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import yaml

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
STARTUP_S = 300  # first render and the pose compile, on a loaded 2-core machine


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


class _Editor:
    """`sculptjax editor` as a subprocess; its stdout lines arrive on a queue."""

    def __init__(self, args):
        self.proc = subprocess.Popen([sys.executable, "-m", "sculptjax", "editor", *args], stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.lines: "queue.Queue[str]" = queue.Queue()
        self.log = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            self.log.append(line)
            self.lines.put(line)

    def wait_for(self, text: str, timeout: float) -> str:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            if text in line:
                return line
        raise AssertionError(f"editor never printed {text!r}; output:\n{''.join(self.log)}")

    def stop(self):
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def _panel_src(page) -> str:
    return page.evaluate("() => [...document.images].map(i => i.src).filter(s => s.startsWith('blob:'))[0] || ''")


def test_type_joint_angle_render_changes_export_matches(demo_dir, demo_inputs, same_points, tmp_path, capsys):
    _need_browser()
    from playwright.sync_api import sync_playwright

    from sculptjax.cli import main
    from sculptjax.editor import initial_state, load_edit_text, preview, preview_vertices
    from sculptjax.io import load_mesh

    port, out = _free_port(), tmp_path / "export"
    editor = _Editor([str(demo_dir), "--port", str(port), "--out", str(out), "--size", "128"])
    try:
        url = editor.wait_for("open http://", STARTUP_S).split("open ")[1].split()[0]
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(url)
            page.wait_for_selector("canvas", timeout=30_000)
            editor.wait_for("connected", 30)  # viser takes input once the view reported its camera
            page.wait_for_function("() => [...document.images].some(i => i.src.startsWith('blob:'))")
            before = _panel_src(page)
            page.get_by_label("joint", exact=True).click()
            page.get_by_role("option", name="left_shoulder", exact=True).click()
            field = page.get_by_label("rotate x (deg)")
            field.click()
            field.fill("65")
            field.press("Enter")
            page.wait_for_function("old => [...document.images].some(i => i.src.startsWith('blob:') && i.src !== old)",
                                   arg=before, timeout=120_000)
            page.get_by_text("1 edits").wait_for(timeout=10_000)
            shot = tmp_path / "editor.png"
            page.screenshot(path=str(shot))
            if os.environ.get("SCULPTJAX_EDITOR_SCREENSHOT"):
                shutil.copy(shot, os.environ["SCULPTJAX_EDITOR_SCREENSHOT"])
            page.get_by_role("button", name="export").click()
            page.get_by_text("exported:").wait_for(timeout=30_000)
            browser.close()
    except Exception as e:  # the editor's own output says why the page did not change
        raise AssertionError(f"{e}\neditor output:\n{''.join(editor.log)}") from e
    finally:
        editor.stop()
    spec = yaml.safe_load((out / "edit.yaml").read_text())
    assert spec["edits"] == [{"op": "pose", "joint": "left_shoulder", "rotate_deg": [65.0, 0.0, 0.0]}]
    rc = main(["edit", str(demo_inputs.mesh_path), str(out / "edit.yaml"), "--skeleton", str(out / "skeleton.json"),
               "--out", str(tmp_path / "edit"), "--size", "32"])
    assert rc == 0, capsys.readouterr().err
    state = load_edit_text(initial_state(demo_inputs.mesh, demo_inputs.skeleton), (out / "edit.yaml").read_text())
    want = preview_vertices(preview(state, 32, with_render=False))
    got = np.asarray(load_mesh(tmp_path / "edit" / "edited.glb").vertices)
    same_points(got, want, 1e-5)
    assert np.abs(want - np.asarray(demo_inputs.mesh.vertices)).max() > 0.05  # the arm did move
