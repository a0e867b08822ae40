"""Export to the trainers' layout, loaded the way their loaders load it."""

import json
import os

import numpy as np
import pytest
import soundfile as sf

from fxh_cli.data import main
from fxh_data.io.safe_pickle import load_restricted
from fxh_data.reader import PreparedDataset

FACEXHUBERT = {"train": list(range(1, 37)) + list(range(41, 77)), "val": [37, 38, 77, 78],
               "test": [39, 40, 79, 80]}
CODETALKER_SUBJECTS = "F2 F3 F4 M3 M4 M5".split()
BIWI_SPLITS = {"train": range(1, 33), "val": range(33, 37), "test": range(37, 41)}  # FaceFormer's data_loader


def load_like_upstream(folder):
    """Walk wav/, match vertices_npy/, look the subject up in templates.pkl (FaceFormer's read_data)."""
    templates = load_restricted(open(os.path.join(folder, "templates.pkl"), "rb").read(), "templates.pkl")
    data = {}
    for root, _, files in os.walk(os.path.join(folder, "wav")):
        for f in sorted(files):
            if not f.endswith("wav"):
                continue
            key = f.replace("wav", "npy")
            subject = "_".join(key.split("_")[:-1])
            vpath = os.path.join(folder, "vertices_npy", key)
            if not os.path.exists(vpath):
                continue
            audio, rate = sf.read(os.path.join(root, f), dtype="float32")
            data[key] = {"audio": audio, "rate": rate, "template": templates[subject].reshape(-1),
                         "vertice": np.load(vpath, allow_pickle=False), "subject": subject,
                         "sentence": int(key.split(".")[0][-2:])}
    return data


@pytest.mark.parametrize("naming", ["faceXhubert", "codetalker"])
def test_export_loads_like_the_trainers_load_it(prepared, tmp_path, naming):
    out = str(tmp_path / "ff")
    assert main(["export", prepared, "-o", out, "--naming", naming, "--quiet"]) == 0
    data = load_like_upstream(out)
    m = json.load(open(os.path.join(prepared, "manifest.json")))
    ds = PreparedDataset(prepared)
    if naming == "faceXhubert":
        got = {split: sum(1 for v in data.values() if v["sentence"] in ids) for split, ids in FACEXHUBERT.items()}
        assert got == {split: len(keys) for split, keys in m["splits"]["faceXhubert"].items()}
    else:
        seen = [v for v in data.values() if v["subject"] in CODETALKER_SUBJECTS]
        got = {split: sum(1 for v in seen if v["sentence"] in ids) for split, ids in BIWI_SPLITS.items()}
        cts = m["splits"]["codetalker"]
        assert got == {"train": len(cts["train"]), "val": len(cts["val"]), "test": len(cts["test-A"])}
        assert all("_e" in k for k in data)
    for key, v in data.items():
        subject, name = key[:-4].split("_")
        sentence = int(name[1:]) + 40 if name.startswith("e") else int(name)
        s = ds[f"{subject}_{sentence:02d}"]
        np.testing.assert_array_equal(v["vertice"], np.asarray(s.vertices).reshape(len(s.vertices), -1))
        np.testing.assert_array_equal(v["audio"], s.audio)
        assert v["rate"] == 16000 and v["vertice"].shape[0] * 640 == len(v["audio"])
        np.testing.assert_array_equal(v["template"], s.template.reshape(-1))
    assert os.path.getsize(os.path.join(out, "templates", "BIWI.ply")) > 0
    assert len(open(os.path.join(out, "regions", "lve.txt")).read().split(",")) == 4996
