"""The pipeline learns audio-driven lip motion: held-out LVE falls below half of the mean-offset
baseline after a few minutes of CPU training with the tiny random encoder."""

import glob

import pytest

pytest.importorskip("torch")
pytest.importorskip("transformers")

from fxh_data.dataset.reader import PreparedDataset  # noqa: E402
from fxh_data.prepare.pipeline import PrepareOptions, prepare  # noqa: E402
from fxh_data.prepare.synth import SynthOptions, synth  # noqa: E402
from fxh_model.checkpoint import load_run  # noqa: E402
from fxh_model.evaluation.evaluate import evaluate  # noqa: E402
from fxh_model.training.trainer import TrainOptions, train  # noqa: E402


@pytest.mark.slow
def test_held_out_lve_below_half_the_mean_offset_baseline(tmp_path):
    corpus, data, run = str(tmp_path / "c"), str(tmp_path / "d"), str(tmp_path / "r")
    # 2 subjects x 30 training sentences; 37–40 are faceXhubert's val (37, 38) and test (39, 40)
    synth(corpus, SynthOptions(subjects=("F2", "M3"), sentences=tuple(range(1, 31)) + (37, 38, 39, 40), seconds=1.0),
          progress=False)
    prepare(sorted(glob.glob(corpus + "/*.tgz")), data, PrepareOptions(progress=False, jobs=2))
    train(data, run, TrainOptions(encoder="tiny", freeze="conv", lr=1e-3, epochs=8, progress=False))
    model, _, _ = load_run(run)
    r = evaluate(model, PreparedDataset(data), "test", surface=False, progress=False)["results"]
    ratio = r["model"]["lve"] / r["mean_offset"]["lve"]
    print(f"held-out LVE: model {r['model']['lve']:.3g}, mean offset {r['mean_offset']['lve']:.3g}, "
          f"template {r['template']['lve']:.3g} (normalised units²); ratio {ratio:.2f}")
    assert ratio < 0.5
    assert r["model"]["mve"] < r["mean_offset"]["mve"]
