"""Small models for the prediction tests (tiny encoder, seeded decoder)."""

from __future__ import annotations

import os
import shutil

import torch

from fxh_model.network.facexhubert import FaceXHuBERT, ModelConfig

# fxh-train's fast settings: a frozen tiny encoder, a 16-unit GRU, the codetalker preset's 4 training sequences
TINY_ARGS = ["--encoder", "tiny", "--lr", "1e-3", "--freeze", "all", "--gru-hidden", "16", "--preset", "codetalker",
             "--quiet"]


def random_decoder_model(alignment: str, vertices: int) -> FaceXHuBERT:
    """The tiny encoder and a decoder with seeded random weights (the trained one starts at zero,
    which would make every output the template), in eval mode; the same weights for each alignment."""
    torch.manual_seed(0)
    m = FaceXHuBERT(ModelConfig(n_vertices=vertices, subjects=["A", "B"], encoder="tiny", alignment=alignment),
                    pretrained=False)
    torch.nn.init.normal_(m.fc.weight, std=0.05)
    return m.eval()


V = 40  # the vertex count of the prediction tests' models and templates


def model_with(alignment: str) -> FaceXHuBERT:
    """``random_decoder_model`` of ``V`` vertices."""
    return random_decoder_model(alignment, V)


def one_torch_thread():
    """For a module-scoped autouse fixture: the tiny encoder's operations are too small to share, and
    on a busy machine two threads make them ~20 times slower."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# docs/CONTRIBUTING.md's "add a model option", step by step: (file, text, replacement). The option:
# a bias on the emotion projection (a parameter the model has only with it).
MODEL_OPTION_STEPS = (
    ("fxh_model/network/facexhubert.py", "    intensities: list[int] = field(default_factory=list)\n",
     "    intensities: list[int] = field(default_factory=list)\n    emotion_bias: bool = False\n"),
    ("fxh_model/network/facexhubert.py",
     "self.emo_vector = nn.Linear(len(cfg.emotions) + len(cfg.intensities), cfg.gru_hidden, bias=False)",
     "self.emo_vector = nn.Linear(len(cfg.emotions) + len(cfg.intensities), cfg.gru_hidden, bias=cfg.emotion_bias)"),
    ("fxh_model/training/options.py", "    front_end_cache_gb: float",
     "    emotion_bias: bool = False\n    front_end_cache_gb: float"),
    ("fxh_cli/train.py", "    add_timeout(p)\n",
     '    p.add_argument("--emotion-bias", action="store_true", default=TrainOptions.emotion_bias,\n'
     '                   help="a bias on the emotion projection")\n    add_timeout(p)\n'),
)


def with_model_option(root: str) -> str:
    """A copy of the model and the command line (``fxh_model``, ``fxh_cli``) under ``root``, with
    ``MODEL_OPTION_STEPS`` applied (each text found exactly once); ``root`` first on PYTHONPATH
    imports them instead of the installed ones."""
    for package, folder in (("fxh_model", "model"), ("fxh_cli", "cli")):
        shutil.copytree(os.path.join(REPO, folder), os.path.join(root, package),
                        ignore=shutil.ignore_patterns("__pycache__"))
    for path, text, replacement in MODEL_OPTION_STEPS:
        path = os.path.join(root, path)
        with open(path, encoding="utf-8") as f:
            source = f.read()
        assert source.count(text) == 1, (path, text)
        with open(path, "w", encoding="utf-8") as f:
            f.write(source.replace(text, replacement))
    return root
