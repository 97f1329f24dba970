"""Export the editor's document: the edit YAML (and the skeleton JSON when there is one), written
atomically (temporary name, then rename) under the output folder."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Dict

from sculptjax.editor.state import EditorState, spec_text
from sculptjax.io.atomic import atomic_path, ensure_writable_dir

__all__ = ["EDIT_FILE", "SKELETON_FILE", "export_document"]

EDIT_FILE = "edit.yaml"
SKELETON_FILE = "skeleton.json"


def export_document(state: EditorState, out_dir) -> Dict[str, str]:
    """Write OUT/edit.yaml (+ OUT/skeleton.json when rigged); returns {name: path}."""
    out = ensure_writable_dir(out_dir)
    files: Dict[str, str] = {}
    sk = state.doc.skeleton
    if sk is not None:
        with atomic_path(Path(out) / SKELETON_FILE) as tmp:
            tmp.write_text(json.dumps(sk.to_dict(), indent=1))
        files["skeleton"] = str(Path(out) / SKELETON_FILE)
    with atomic_path(Path(out) / EDIT_FILE) as tmp:
        tmp.write_text(spec_text(state.doc, SKELETON_FILE if sk is not None else None))
    files["edit"] = str(Path(out) / EDIT_FILE)
    return files
