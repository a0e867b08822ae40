"""Small models for the prediction tests (tiny encoder, seeded decoder)."""

from __future__ import annotations

import torch

from fxh_model.network.facexhubert import FaceXHuBERT, ModelConfig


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
