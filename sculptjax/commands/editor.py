"""`sculptjax editor MESH_OR_RUN_DIR`: the browser editor (viser) on a mesh or a run folder."""

from __future__ import annotations

from typing import NamedTuple


def add_parser(sub) -> None:
    p = sub.add_parser(
        "editor", help="interactive 3-D editor in the browser; exports edit YAML (+ skeleton JSON)",
        description="Open MESH (OBJ/GLB/GLTF/PLY) or a run folder (demo or sculpt output) in a browser "
                    "editor: pose joints, auto-rig and edit the skeleton, drag ARAP handles, rotate / "
                    "translate / scale, carve, add objects, with undo/redo and a live coarse render "
                    "from the photo camera. Export writes OUT/edit.yaml (and OUT/skeleton.json when "
                    "rigged) for `sculptjax edit`, `sculpt` and sweeps. Serves on 127.0.0.1 unless "
                    "--host says otherwise, and accepts connections only from its own page "
                    "(see --allow-origin).")
    p.add_argument("input", metavar="MESH_OR_RUN_DIR", help="mesh file or run folder")
    p.add_argument("--skeleton", default=None, help="skeleton JSON (default: skeleton.json beside the mesh)")
    p.add_argument("--edit", default=None, help="edit YAML to start from")
    p.add_argument("--port", type=int, default=8080, help="port (default 8080)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1, this machine only)")
    p.add_argument("--out", default="editor_out",
                   help="export folder, created at the first Export (default editor_out)")
    p.add_argument("--allow-origin", action="append", default=[], metavar="ORIGIN",
                   help="also accept the page at ORIGIN (scheme://host:port, e.g. a proxy's "
                        "https://lab.example:8443); repeatable. Without it only the editor's own page "
                        "(127.0.0.1, localhost, [::1] or --host, on --port) and clients that send no "
                        "Origin (scripts) may connect")
    p.add_argument("--size", type=int, default=512, help="coarse-render side in pixels (default 512)")
    p.set_defaults(func=run)


def check_port_free(host: str, port: int) -> None:
    """InputError unless ``host:port`` can be bound now."""
    import socket

    from sculptjax.errors import InputError

    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server will: TIME_WAIT is free
        try:
            s.bind((host, port))
        except OSError as e:
            raise InputError(f"cannot listen on {host}:{port}: {e.strerror}; pick another --port") from None


def is_loopback(host: str) -> bool:
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def load_start_spec(state, path):
    """The state with the ``--edit`` file loaded; InputError naming ``path:line`` when it does not
    parse or does not apply to the mesh (checked before anything is served or written)."""
    from pathlib import Path

    from sculptjax.editor import load_edit_text
    from sculptjax.editor.inputs import read_text_file
    from sculptjax.editor.preview import check_spec_applies
    from sculptjax.errors import InputError

    p = Path(path)
    text = read_text_file(p, "edit spec")
    loaded = load_edit_text(state, text, str(p), base_dir=p.parent)
    if loaded.error is not None:
        raise InputError(loaded.error)
    check_spec_applies(state, text, str(p), base_dir=p.parent)
    return loaded


class EditorSession(NamedTuple):
    """A started editor: the viser server, the controller, the UI's widgets, the page's URL."""

    server: object
    app: object
    widgets: dict
    url: str


def start_editor(args) -> EditorSession:
    """Check every input, then serve the editor (returns at once; ``server.stop()`` ends it).
    Nothing is written, and no output folder made, before the first Export."""
    import sys

    from sculptjax.deform import auto_rig
    from sculptjax.editor import EditorApp, initial_state, load_inputs
    from sculptjax.editor.origin import editor_origins, start_checked_server, url_host
    from sculptjax.editor.paths import panel_roots
    from sculptjax.editor.ui import build_ui
    from sculptjax.errors import InputError
    from sculptjax.io.atomic import check_output_dir

    if not 16 <= args.size <= 2048:
        raise InputError(f"--size must be in 16..2048, got {args.size}")
    if not 1 <= args.port <= 65535:
        raise InputError(f"--port must be in 1..65535, got {args.port}")
    origins = editor_origins(args.host, args.port, args.allow_origin)
    inputs = load_inputs(args.input, args.skeleton)
    out = check_output_dir(args.out)  # created by the first Export, not before
    state = initial_state(inputs.mesh, inputs.skeleton, source=str(inputs.mesh_path))
    if args.edit is not None:
        state = load_start_spec(state, args.edit)
    check_port_free(args.host, args.port)
    print(f"sculptjax editor: {inputs.mesh_path} ({inputs.mesh.num_faces} faces), "
          f"skeleton: {inputs.skeleton_path or 'none'}; preparing the first render ...", flush=True)
    app = EditorApp(state, out, size=args.size)

    def refused(origin: str) -> None:
        print(f"sculptjax editor: refused a connection from the page at {origin}: not this editor's page "
              f"(--allow-origin {origin} admits it)", file=sys.stderr, flush=True)

    server = start_checked_server(args.host, args.port, origins, refused)
    if server.get_port() != args.port:
        server.stop()
        raise InputError(f"port {args.port} was taken while starting; pick another --port")
    widgets = build_ui(server, app, auto_rig, panel_roots(inputs.mesh_path, out))
    shown = "127.0.0.1" if args.host in ("0.0.0.0", "::") else url_host(args.host)
    return EditorSession(server, app, widgets, f"http://{shown}:{args.port}/")


def run(args) -> int:
    import sys
    import time

    session = start_editor(args)
    if not is_loopback(args.host):
        print(f"sculptjax editor: warning: listening on {args.host}, reachable from other machines; "
              "the editor has no authentication", file=sys.stderr, flush=True)
    print(f"sculptjax editor: open {session.url} (exports go to {session.app.out_dir}); Ctrl+C stops",
          flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        session.server.stop()
    return 0
