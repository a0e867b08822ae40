"""The README's Python API example, run exactly as written (prepare → validate → read → DataLoader →
predict → evaluate) in a folder holding what it expects: a synthetic corpus in ``demo/corpus``
and a run of fxh-train (tiny random encoder) in ``demo/run``."""

import math
import os

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

from readme_code import readme_python  # noqa: E402

from fxh_data.prepare.pipeline import PrepareOptions, prepare  # noqa: E402
from fxh_data.prepare.synth import SynthOptions, synth  # noqa: E402
from fxh_model.training.trainer import TrainOptions, train  # noqa: E402

# F1, the example's subject, with train (1, 2, 41, 42) and test (39, 79) sentences of the faceXhubert preset
CORPUS = SynthOptions(subjects=("F1", "F2"), sentences=(1, 2, 39, 41, 42, 79), seconds=0.3)
BIWI_VERTICES = 23370
SAMPLES_PER_FRAME = 640  # 16 kHz at BIWI's 25 fps
SPEECH_FRAMES = 288  # the bundled 11.52 s recording at 25 fps


def test_the_readme_python_api_example_runs_as_written(tmp_path, monkeypatch):
    code = readme_python("Python API")
    monkeypatch.chdir(tmp_path)
    made = synth("demo/corpus", CORPUS, progress=False)
    # the run the example loads, trained on a dataset prepared the same way elsewhere
    archives = sorted(os.path.join("demo/corpus", a) for a in made["archives"])
    prepare(archives, str(tmp_path / "train_ds"), PrepareOptions(progress=False))
    train(str(tmp_path / "train_ds"), "demo/run", TrainOptions(encoder="tiny", epochs=1, freeze="conv", lr=1e-3,
                                                               progress=False))
    ns: dict = {}
    exec(compile(code, "README.md (Python API)", "exec"), ns)

    counts = ns["result"].manifest.counts
    assert counts.written == made["sequences"] and counts.input_sequences == counts.written + counts.skipped
    assert ns["report"].ok, ns["report"].errors
    s = ns["s"]
    t = len(s.vertices)
    assert s.key == "F1_41" and s.vertices.shape == (t, BIWI_VERTICES, 3) and s.vertices.dtype == np.float32
    assert s.audio.shape == (t * SAMPLES_PER_FRAME,) and s.audio.dtype == np.float32
    assert ns["raw"].shape == s.vertices.shape and ns["raw"].dtype == np.float64
    raw_template = ns["ds"].template("F1", raw=True)
    assert np.abs(ns["raw"] - raw_template).max() < 0.2 * np.ptp(raw_template)  # the corpus' units, near its face
    batch = ns["batch"]
    frames = batch["vertices"].shape[1]
    assert batch["vertices"].shape == (1, frames, BIWI_VERTICES, 3) and batch["vertices"].dtype == torch.float32
    assert batch["audio"].shape == (1, frames * SAMPLES_PER_FRAME) and batch["audio"].dtype == torch.float32
    padded, torch_dataset = ns["padded"], ns["train"]
    assert len(padded.keys) == 4 and padded.vertices.shape[0] == 4 and padded.audio.shape[0] == 4
    for b, key in enumerate(padded.keys):  # each sample as the dataset gives it, zeros after
        item = torch_dataset[torch_dataset.keys.index(key)]
        t, n = padded.frames[b], padded.samples[b]
        assert torch.equal(padded.vertices[b, :t], item["vertices"]) and not padded.vertices[b, t:].any()
        assert torch.equal(padded.audio[b, :n], item["audio"]) and not padded.audio[b, n:].any()
    predictor = ns["predictor"]
    assert (predictor.checkpoint.which, predictor.subjects, predictor.emotions) == ("best", ["F1", "F2"],
                                                                                  ["neutral", "expressive"])
    assert ns["predicted"]["weights"]["path"] == predictor.checkpoint.path
    predicted = np.load(ns["predicted"]["npy"])
    assert predicted.shape == (SPEECH_FRAMES, BIWI_VERTICES, 3) and predicted.dtype == np.float32
    results = ns["scores"]["results"]
    assert set(results) == {"model", "template", "mean_offset"}
    assert math.isfinite(results["model"]["mve_raw"]) and results["model"]["mve_raw"] > 0
