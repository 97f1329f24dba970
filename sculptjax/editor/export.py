"""Export the editor's document: the edit YAML (and the skeleton JSON when there is one), written
as one output set (``io.atomic_output_set``): the files land in the output folder together, or
none of them does."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Dict

from sculptjax.editor.state import EditorState, spec_text
from sculptjax.io.atomic import atomic_output_set

__all__ = ["EDIT_FILE", "SKELETON_FILE", "export_document"]

EDIT_FILE = "edit.yaml"
SKELETON_FILE = "skeleton.json"


def export_document(state: EditorState, out_dir) -> Dict[str, str]:
    """Write OUT/edit.yaml (+ OUT/skeleton.json when rigged), creating OUT; returns {name: path}."""
    out = Path(out_dir)
    sk = state.doc.skeleton
    names = {"edit": EDIT_FILE, **({"skeleton": SKELETON_FILE} if sk is not None else {})}
    with atomic_output_set(out) as stage:
        if sk is not None:
            (stage / SKELETON_FILE).write_text(json.dumps(sk.to_dict(), indent=1))
        (stage / EDIT_FILE).write_text(spec_text(state.doc, SKELETON_FILE if sk is not None else None))
    return {k: str(out / v) for k, v in names.items()}
