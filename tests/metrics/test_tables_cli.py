"""Tables in Table 1's layout, the manifest reader, and `sculptjax eval` (all-or-nothing output)."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sculptjax.cli import main
from sculptjax.errors import InputError
from sculptjax.metrics import load_manifest, summarize, summary_latex, summary_markdown, write_tables

ROWS = [
    dict(input="a", coarse="b", enhanced="c", category="pose", method="ours", dino=0.8, clip_i=0.9, d_rmse=2.0),
    dict(input="a", coarse="b", enhanced="d", category="Serial_Addition", method="ours", dino=0.6, clip_i=0.7,
         d_rmse=1.0),
    dict(input="a", coarse="b", enhanced="b", category="pose", method="coarse rendering", dino=0.5, clip_i=0.6,
         d_rmse=0.0),
]


def test_summary_means_and_layout():
    s = summarize(ROWS)
    assert s["overall"]["ours"]["dino"] == pytest.approx(0.7) and s["overall"]["ours"]["n"] == 2
    assert s["overall"]["ours"]["d_rmse"] == pytest.approx(1.5)
    assert list(s["by_category"]) == ["pose", "serial addition"]  # SculptingBench order, names normalised
    assert s["by_category"]["pose"]["coarse rendering"]["clip_i"] == pytest.approx(0.6)
    md = summary_markdown(ROWS)
    assert "| Method | DINO \u2191 | CLIP-I \u2191 | D-RMSE \u2193 | N |" in md
    assert "| ours | 0.700 | 0.800 | 1.50 | 2 |" in md
    assert "| serial addition | ours | 0.600 | 0.700 | 1.00 | 1 |" in md
    tex = summary_latex(ROWS)
    assert r"ours & 0.700 & 0.800 & 1.50 \\" in tex and r"\toprule" in tex
    with pytest.raises(InputError):
        summarize([])


def test_write_tables_is_all_or_nothing(tmp_path, monkeypatch):
    paths = write_tables(ROWS, tmp_path / "ok")
    assert sorted(Path(p).name for p in paths.values()) == ["results.csv", "table1.md", "table1.tex"]
    rows = list(csv.DictReader(open(paths["results.csv"])))
    assert len(rows) == 3 and rows[1]["category"] == "serial addition" and float(rows[0]["dino"]) == 0.8
    calls = {"n": 0}
    real = Path.write_text

    def flaky(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError("disk full")
        return real(self, *a, **k)

    monkeypatch.setattr(Path, "write_text", flaky)
    with pytest.raises(InputError, match="disk full"):  # the OSError, named with its file
        write_tables(ROWS, tmp_path / "bad")
    assert list((tmp_path / "bad").iterdir()) == []


def _write_bench(tmp_path, rng, n=3, fmt="csv"):
    cats = ["pose", "carving", "rotation"]
    recs = []
    for i in range(n):
        for k in ("input", "coarse", "enhanced"):
            im = rng.integers(0, 256, (40 + 3 * i, 52, 4 if k == "coarse" else 3), dtype=np.uint8)
            Image.fromarray(im).save(tmp_path / f"{k}{i}.png")
        recs.append(dict(input=f"input{i}.png", coarse=f"coarse{i}.png", enhanced=f"enhanced{i}.png",
                         category=cats[i % 3], method="ours" if i else "sdedit"))
    if fmt == "csv":
        with open(tmp_path / "m.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(recs[0]))
            w.writeheader()
            w.writerows(recs)
        return tmp_path / "m.csv"
    (tmp_path / "m.json").write_text(json.dumps({"examples": recs}))
    return tmp_path / "m.json"


def test_manifest_reader(tmp_path, rng):
    m = _write_bench(tmp_path, rng, fmt="json")
    ex = load_manifest(m)
    assert len(ex) == 3 and Path(ex[0].input).is_absolute() and ex[1].category == "carving"
    (tmp_path / "bad.csv").write_text("input,coarse\ninput0.png,coarse0.png\n")
    with pytest.raises(InputError, match="missing enhanced"):
        load_manifest(tmp_path / "bad.csv")
    (tmp_path / "gone.csv").write_text("input,coarse,enhanced\ninput0.png,coarse0.png,nope.png\n")
    with pytest.raises(InputError, match="nope.png does not exist"):
        load_manifest(tmp_path / "gone.csv")


def test_eval_cli(tmp_path, rng, tiny_folders, capsys):
    paths, _ = tiny_folders
    manifest = _write_bench(tmp_path, rng)
    args = ["eval", "--manifest", str(manifest), "--dino", paths["dino"], "--clip", paths["clip"],
            "--midas", paths["midas"], "--batch-size", "4"]
    assert main(args + ["--out", str(tmp_path / "out")]) == 0
    rows = list(csv.DictReader(open(tmp_path / "out" / "results.csv")))
    assert len(rows) == 3 and all(0 < float(r["d_rmse"]) for r in rows)
    assert all(-1 <= float(r["dino"]) <= 1 and -1 <= float(r["clip_i"]) <= 1 for r in rows)
    md = (tmp_path / "out" / "table1.md").read_text()
    assert "| sdedit |" in md and "| carving | ours |" in md
    # bad input: an unreadable image, a wrong model folder -> one-line error, exit 2, no tables
    (tmp_path / "enhanced1.png").write_bytes(b"garbage")
    assert main(args + ["--out", str(tmp_path / "out2")]) == 2
    err = capsys.readouterr().err
    assert "cannot read image" in err and "enhanced1.png" in err and "Traceback" not in err
    assert not (tmp_path / "out2").exists() or not any((tmp_path / "out2").iterdir())
    Image.fromarray(rng.integers(0, 256, (40, 52, 3), dtype=np.uint8)).save(tmp_path / "enhanced1.png")
    wrong = ["eval", "--manifest", str(manifest), "--dino", paths["clip"], "--out", str(tmp_path / "out3")]
    assert main(wrong) == 2
    assert "clip_vision_model" in capsys.readouterr().err
    assert not (tmp_path / "out3").exists() or not any((tmp_path / "out3").iterdir())
