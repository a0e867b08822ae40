"""docs/CONTRIBUTING.md's recipes, followed literally: what they say to add reaches what they say
it reaches."""

import json
import os
import subprocess
import sys

import pytest


def test_a_model_option_added_as_contributing_says_reaches_help_the_run_config_and_training(prepared, tmp_path):
    """"Adding a model variant", anything else: a ``ModelConfig`` field used in ``FaceXHuBERT``, a
    ``TrainOptions`` field of the same name and its ``fxh-train`` option, and nothing more
    (``MODEL_OPTION_STEPS``, applied to a copy of the code): the option is in ``--help``, in the
    run's config (model and training), in the trained weights, and a resumed run keeps it."""
    pytest.importorskip("torch")
    pytest.importorskip("transformers")
    from model_kit import MODEL_OPTION_STEPS, TINY_ARGS, with_model_option

    from fxh_model.checkpoint import load_checkpoint

    with open(os.path.join(os.path.dirname(__file__), "..", "docs", "CONTRIBUTING.md"), encoding="utf-8") as f:
        recipe = f.read()
    for path, _, _ in MODEL_OPTION_STEPS:  # the steps touch the files the recipe names, and no other
        assert f"`{path.replace('fxh_model/', 'model/').replace('fxh_cli/', 'cli/')}`" in recipe, path
    root = with_model_option(str(tmp_path / "code"))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]),
           "HF_HUB_OFFLINE": "1"}

    def fxh_train(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-c", "import sys; from fxh_cli.train import main; sys.exit(main())",
                               *args], env=env, capture_output=True, text=True, timeout=600)

    shown = fxh_train("--help")
    assert shown.returncode == 0 and "--emotion-bias  a bias on the emotion projection\n" in shown.stdout
    run = str(tmp_path / "run")
    trained = fxh_train(prepared, "-o", run, "--epochs", "1", "--emotion-bias", *TINY_ARGS)
    assert trained.returncode == 0, trained.stderr
    with open(os.path.join(run, "config.json")) as f:
        config = json.load(f)
    assert config["model"]["emotion_bias"] is True and config["train"]["emotion_bias"] is True
    weights, _, _ = load_checkpoint(run)
    assert weights["emo_vector.bias"].shape == (config["model"]["gru_hidden"],)
    refused = fxh_train(prepared, "-o", run, "--epochs", "2", "--resume", *TINY_ARGS)
    assert refused.returncode == 2 and refused.stderr.strip().endswith(
        f"{run} was started with --emotion-bias True (not False): resume with the same options (only --epochs, "
        "--workers, --device, --save-every, --compile may change)"), refused.stderr
