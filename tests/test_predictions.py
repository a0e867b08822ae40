"""Predictions files (fxh_data/dataset/predictions.py): values beyond float32 or of the wrong length
are refused by every command that reads them."""

import os

import numpy as np
from kit import (
    one_line,
)

from fxh_cli.data import main
from fxh_data.dataset.reader import PreparedDataset


def test_predictions_beyond_float32_or_of_the_wrong_length_are_refused_everywhere(prepared, tmp_path, capsys):
    """export/preview --npy and fxh-eval --predictions read predictions with one check: NaN, inf
    and float64 values that overflow float32 are one line, nothing written; preview refuses a
    prediction whose length is not its --key's."""
    ds = PreparedDataset(prepared)
    key = ds.split("train")[0]
    s = ds[key]
    raw = ds.to_raw(s.subject, s.vertices, s.framestats).astype(np.float64)
    for name, values in (("nan", np.full_like(raw, np.nan)), ("huge", raw * 1e300)):
        path = tmp_path / f"{name}.npy"
        np.save(path, values)
        for args in (["export", prepared, "--format", "pc2", "--npy", str(path), "-o", str(tmp_path / "out.pc2")],
                     ["preview", prepared, "--npy", str(path), "-o", str(tmp_path / "out.mp4")]):
            capsys.readouterr()
            assert main(args) == 2
            assert "not finite in float32" in one_line(capsys.readouterr().err)
    short = tmp_path / "short.npy"
    np.save(short, raw[:-1])
    assert main(["preview", prepared, "--key", key, "--npy", str(short), "-o", str(tmp_path / "out.mp4")]) == 2
    assert f"but {key} has {len(raw)}" in one_line(capsys.readouterr().err)
    assert sorted(os.listdir(tmp_path)) == ["huge.npy", "nan.npy", "short.npy"]
