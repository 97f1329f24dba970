"""`sculptjax editor` on bad input: one-line errors with exit 2, before any server starts."""

import socket

import pytest

from sculptjax.cli import main


def _one_line_error(capsys):
    err = capsys.readouterr().err.strip()
    assert err.startswith("sculptjax editor: error:") and "\n" not in err and "Traceback" not in err
    return err


def test_mesh_without_faces_exits_2(tmp_path, capsys):
    points = tmp_path / "points.obj"
    points.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    assert main(["editor", str(points), "--port", "8799", "--out", str(tmp_path / "o")]) == 2
    assert "no triangles" in _one_line_error(capsys)


def test_port_in_use_exits_2(demo_dir, tmp_path, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        assert main(["editor", str(demo_dir), "--port", str(port), "--out", str(tmp_path / "o")]) == 2
    err = _one_line_error(capsys)
    assert f"127.0.0.1:{port}" in err and "--port" in err


@pytest.mark.parametrize("args, needle", [(["--size", "4"], "--size"), (["--port", "70000"], "--port")])
def test_bad_options_exit_2(demo_dir, tmp_path, capsys, args, needle):
    assert main(["editor", str(demo_dir), *args, "--out", str(tmp_path / "o")]) == 2
    assert needle in _one_line_error(capsys)


def test_run_dir_without_mesh_and_bad_edit_spec_exit_2(demo_dir, tmp_path, capsys):
    empty = tmp_path / "run"
    empty.mkdir()
    assert main(["editor", str(empty), "--port", "8799", "--out", str(tmp_path / "o")]) == 2
    assert "no mesh file" in _one_line_error(capsys)
    spec = tmp_path / "bad.yaml"
    spec.write_text("edits:\n  - {op: pose, joint: left_elbow, rotate_deg: [0, 0, 10]}\n"
                    "  - {op: pose, joint: wing, rotate_deg: [0, 0, 10]}\n")
    assert main(["editor", str(demo_dir), "--edit", str(spec), "--port", "8799", "--out", str(tmp_path / "o")]) == 2
    err = _one_line_error(capsys)
    assert f"{spec}:3" in err and "wing" in err


@pytest.mark.parametrize("host, loopback", [("127.0.0.1", True), ("localhost", True), ("::1", True),
                                            ("0.0.0.0", False), ("192.168.1.4", False), ("example.org", False)])
def test_non_loopback_hosts_are_the_ones_warned_about(host, loopback):
    from sculptjax.commands.editor import is_loopback

    assert is_loopback(host) is loopback
