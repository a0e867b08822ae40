"""docs/CONTRIBUTING.md's recipes, followed literally."""

import csv
import json
import re
from dataclasses import dataclass

import numpy as np
import pytest

from fxh_cli.data import main
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.exports import formats
from fxh_data.exports.formats import FILE, ExportFormat, OneSequence
from fxh_data.io.atomic import write_bytes


def test_the_export_format_recipe(prepared, tmp_path, monkeypatch, capsys):
    """Adding an export format: the CSV of each frame's centroid, as the recipe writes it, is
    one entry of EXPORTS and its writer; fxh-data export then offers it, writes it and says so."""
    def help_text() -> str:
        with pytest.raises(SystemExit) as exit_:
            main(["export", "--help"])
        assert exit_.value.code == 0
        return capsys.readouterr().out

    def choices(text: str) -> list[str]:
        return re.search(r"--format \{([^}]*)\}", text)[1].split(",")

    assert choices(help_text()) == list(formats.EXPORTS) == ["faceformer", "pc2", "mdd", "obj", "ply", "exr"]

    # The recipe's code, as it stands there.
    @dataclass(frozen=True)
    class CentroidsWritten:
        format: str
        table: str
        frames: int

    def write_centroids(seq: OneSequence, path: str) -> CentroidsWritten:
        rows = "".join(f"{t},{x!r},{y!r},{z!r}\n" for t, (x, y, z) in enumerate(seq.frames.mean(axis=1).tolist()))
        write_bytes(path, ("frame,x,y,z\n" + rows).encode())
        return CentroidsWritten("csv", path, len(seq.frames))

    entry = ExportFormat("csv", "frame centroids", FILE, (), write_centroids,
                         lambda w: f"wrote {w.frames} frame centroids to {w.table}")
    monkeypatch.setitem(formats.EXPORTS, "csv", entry)  # the recipe's EXPORTS["csv"] = …, undone afterwards

    text = " ".join(help_text().split())  # unwrapped
    assert choices(text) == list(formats.EXPORTS) == ["faceformer", "pc2", "mdd", "obj", "ply", "exr", "csv"]
    assert "exr vertex animation texture, csv frame centroids" in text
    assert "pc2, mdd, exr, csv: the file to write (.pc2, .mdd, .exr or .csv appended if missing;" in text
    assert "pc2/mdd/exr/csv: replace existing output files" in text

    ds = PreparedDataset(prepared)
    s = ds["F1_41"]
    raw = ds.to_raw(s.subject, s.vertices, s.framestats)  # the frames the writer is handed: raw units
    out = tmp_path / "centroids"
    assert main(["export", prepared, "--format", "csv", "--key", "F1_41", "-o", str(out)]) == 0
    assert capsys.readouterr().out == f"wrote {len(raw)} frame centroids to {out}.csv\n"
    with open(f"{out}.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["frame", "x", "y", "z"] and len(rows) == len(raw) + 1
    assert np.array_equal(np.array(rows[1:], float), np.column_stack([np.arange(len(raw)), raw.mean(axis=1)]))

    # the table's promise for a FILE format: an existing file is refused without --force, kept as it was
    before = (tmp_path / "centroids.csv").read_bytes()
    assert main(["export", prepared, "--format", "csv", "--key", "F1_41", "-o", str(out)]) == 2
    assert capsys.readouterr().err == (f"fxh-data export: error: {out}.csv: exists; fxh does not overwrite files "
                                       "unless --force\n")
    assert (tmp_path / "centroids.csv").read_bytes() == before
    assert main(["export", prepared, "--format", "csv", "--key", "F1_41", "-o", str(out), "--force", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == {"format": "csv", "table": f"{out}.csv", "frames": len(raw)}
