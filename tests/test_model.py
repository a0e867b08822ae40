"""The FaceXHuBERT reference model: parameter parity with the paper, frame arithmetic, loading."""

import math
import os

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

from kit import legacy_state  # noqa: E402

from fxh_model.checkpoint import CheckpointError, load_released  # noqa: E402
from fxh_model.network.encoder import FREEZE_PRESETS, EncoderError, freeze, load_encoder, tiny_config  # noqa: E402
from fxh_model.network.facexhubert import FaceXHuBERT, ModelConfig, encoder_frames, padding_for, trainable_parameters  # noqa: E402

BIWI_SUBJECTS = [f"F{i}" for i in range(1, 9)] + [f"M{i}" for i in range(1, 7)]
# docs/facts.md §5, checked against paper Tables 3 and 4
TABLE3 = {"none": 114_166_622, "conv": 109_966_174, "conv+projection": 109_571_166, "paper": 95_395_422,
          "layers:4": 81_219_678, "layers:6": 67_043_934, "layers:8": 52_868_190, "layers:10": 38_692_446,
          "layers:11": 31_604_574, "all": 19_795_678}
TABLE4 = {(1, 256): 95_000_670, (2, 128): 85_385_566, (2, 64): 80_491_230, (2, 32): 78_071_710}


def test_trainable_parameters_match_the_paper():
    model = FaceXHuBERT(ModelConfig(23370, BIWI_SUBJECTS), pretrained=False)  # hubert-base config, random weights
    assert set(TABLE3) == set(FREEZE_PRESETS)
    for preset, expected in TABLE3.items():
        freeze(model.audio_encoder, preset)
        assert trainable_parameters(model) == expected, preset
    for (layers, hidden), expected in TABLE4.items():
        m = FaceXHuBERT(ModelConfig(23370, BIWI_SUBJECTS, gru_layers=layers, gru_hidden=hidden), pretrained=False)
        assert trainable_parameters(m) == expected, (layers, hidden)


@pytest.fixture(scope="module")
def tiny():
    torch.manual_seed(0)
    return FaceXHuBERT(ModelConfig(50, ["A", "B"], encoder="tiny")).eval()


@pytest.mark.parametrize("frames", [1, 2, 7, 25, 61])
def test_T_frames_of_audio_give_exactly_T_frames(tiny, frames):
    audio = torch.randn(1, frames * 640)
    # the trap: HuBERT alone gives 2T - 1 frames for 640·T samples (docs/facts.md §4)
    raw = tiny.audio_encoder(audio).last_hidden_state
    assert raw.shape[1] == encoder_frames(frames * 640) == (2 * frames - 1 if frames > 0 else 0)
    feats = tiny.encode(audio, frames)
    assert feats.shape == (1, frames, 2 * 32)
    out = tiny(audio, frames, torch.eye(2)[:1], torch.eye(2)[:1], torch.zeros(1, 50, 3))
    assert out.shape == (1, frames, 50, 3)


@pytest.mark.parametrize("fps, frames", [(30, 1), (30, 2), (30, 9), (30, 30), (60, 13)])
def test_non_integer_rate_ratio_keeps_every_frame(fps, frames):
    # VOCASET's 30 fps: T frames own floor(T·16000/30) samples, 533⅓ a frame (paper A.2)
    model = FaceXHuBERT(ModelConfig(10, ["A"], encoder="tiny", output_fps=fps)).eval()
    n = frames * 16000 // fps
    left, right = padding_for(n, frames, model.ratio)
    assert encoder_frames(n + left + right) >= math.ceil(50 / fps * frames)
    feats = model.encode(torch.randn(1, n), frames)
    assert feats.shape == (1, frames, math.ceil(50 / fps) * 32)


def test_zero_initialised_output_starts_at_the_template(tiny):
    template = torch.randn(1, 50, 3)
    out = tiny(torch.randn(1, 3 * 640), 3, torch.eye(2)[1:], torch.eye(2)[:1], template)
    assert torch.equal(out, template[:, None].expand(1, 3, 50, 3))


def test_local_directory_loads_offline_and_missing_id_fails_in_one_line(tmp_path):
    from transformers import HubertModel

    assert os.environ.get("HF_HUB_OFFLINE") == "1"
    torch.manual_seed(1)
    ref = HubertModel(tiny_config())
    ref.save_pretrained(tmp_path / "hubert")
    loaded = load_encoder(str(tmp_path / "hubert"))
    for (k, a), (_, b) in zip(ref.state_dict().items(), loaded.state_dict().items(), strict=True):
        assert torch.equal(a, b), k
    with pytest.raises(EncoderError) as e:
        load_encoder("no-such-org/no-such-hubert")
    msg = str(e.value)
    assert "\n" not in msg and "no-such-org/no-such-hubert" in msg and "--encoder" in msg


def test_released_checkpoint_layout_loads_weights_only(tmp_path):
    torch.manual_seed(2)
    ref = FaceXHuBERT(ModelConfig(23370, BIWI_SUBJECTS, alignment="upstream"), pretrained=False).eval()
    state = legacy_state(ref)
    assert any(k.endswith("pos_conv_embed.conv.weight_g") for k in state)
    path = tmp_path / "FaceXHuBERT.pth"
    torch.save(state, path)
    model = load_released(str(path), BIWI_SUBJECTS)
    assert model.cfg.alignment == "upstream"  # the released weights were trained without fxh's padding
    audio = torch.randn(1, 5 * 640)
    args = (torch.eye(14)[3:4], torch.eye(2)[1:], torch.randn(1, 23370, 3))
    with torch.no_grad():
        # non-zero output weights, so the comparison sees the encoder and the decoder
        for m in (ref, model):
            torch.manual_seed(3)
            torch.nn.init.normal_(m.fc.weight, std=0.01)
        assert torch.equal(ref(audio, 5, *args), model(audio, 5, *args))


class Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned > /tmp/fxh-pwned",))


def test_a_pickle_with_code_is_refused(tmp_path):
    path = tmp_path / "evil.pth"
    torch.save({"fc.weight": Evil()}, path)
    with pytest.raises(CheckpointError, match="weights-only"):
        load_released(str(path), BIWI_SUBJECTS)
    assert not os.path.exists("/tmp/fxh-pwned")
