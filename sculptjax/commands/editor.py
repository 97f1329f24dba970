"""`sculptjax editor MESH_OR_RUN_DIR`: the browser editor (viser) on a mesh or a run folder."""

from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser(
        "editor", help="interactive 3-D editor in the browser; exports edit YAML (+ skeleton JSON)",
        description="Open MESH (OBJ/GLB/GLTF/PLY) or a run folder (demo or sculpt output) in a browser "
                    "editor: pose joints, auto-rig and edit the skeleton, drag ARAP handles, rotate / "
                    "translate / scale, carve, add objects, with undo/redo and a live coarse render "
                    "from the photo camera. Export writes OUT/edit.yaml (and OUT/skeleton.json when "
                    "rigged) for `sculptjax edit`, `sculpt` and sweeps. Serves on 127.0.0.1 unless "
                    "--host says otherwise.")
    p.add_argument("input", metavar="MESH_OR_RUN_DIR", help="mesh file or run folder")
    p.add_argument("--skeleton", default=None, help="skeleton JSON (default: skeleton.json beside the mesh)")
    p.add_argument("--edit", default=None, help="edit YAML to start from")
    p.add_argument("--port", type=int, default=8080, help="port (default 8080)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1, this machine only)")
    p.add_argument("--out", default="editor_out", help="export folder (default editor_out)")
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


def run(args) -> int:
    import sys
    import time

    from sculptjax.deform import auto_rig
    from sculptjax.editor import EditorApp, initial_state, load_edit_text, load_inputs
    from sculptjax.errors import InputError
    from sculptjax.io.atomic import check_output_dir, ensure_writable_dir

    if not 16 <= args.size <= 2048:
        raise InputError(f"--size must be in 16..2048, got {args.size}")
    if not 1 <= args.port <= 65535:
        raise InputError(f"--port must be in 1..65535, got {args.port}")
    inputs = load_inputs(args.input, args.skeleton)
    check_output_dir(args.out)
    state = initial_state(inputs.mesh, inputs.skeleton, source=str(inputs.mesh_path))
    if args.edit is not None:
        from pathlib import Path

        p = Path(args.edit)
        if not p.is_file():
            raise InputError(f"edit spec {p} does not exist")
        state = load_edit_text(state, p.read_text(), str(p), base_dir=p.parent)
        if state.error is not None:
            raise InputError(state.error)
    check_port_free(args.host, args.port)
    out = ensure_writable_dir(args.out)  # only once every input is known good
    print(f"sculptjax editor: {inputs.mesh_path} ({inputs.mesh.num_faces} faces), "
          f"skeleton: {inputs.skeleton_path or 'none'}; preparing the first render ...", flush=True)
    app = EditorApp(state, out, size=args.size)
    import viser

    from sculptjax.editor.ui import build_ui

    server = viser.ViserServer(host=args.host, port=args.port, verbose=False)
    if server.get_port() != args.port:
        server.stop()
        raise InputError(f"port {args.port} was taken while starting; pick another --port")
    build_ui(server, app, auto_rig)
    if not is_loopback(args.host):
        print(f"sculptjax editor: warning: listening on {args.host}, reachable from other machines; "
              "the editor has no authentication", file=sys.stderr, flush=True)
    shown = "127.0.0.1" if args.host in ("0.0.0.0", "::") else args.host
    print(f"sculptjax editor: open http://{shown}:{args.port}/ (exports go to {out}); Ctrl+C stops",
          flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        server.stop()
    return 0
