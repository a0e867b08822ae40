"""HuBERT encoder: loading (hub id, local directory, or the built-in tiny config) and freezing."""

from __future__ import annotations

import contextlib
import os

from fxh_data.errors import EncoderError, UsageError

DEFAULT_ENCODER = "facebook/hubert-base-ls960"
TINY = "tiny"
HUB_TIMEOUT_S = 5.0  # seconds the one request that tells whether the hub is reachable may take

# Freezing presets: which parts of the encoder get no gradient (FaceXHuBERT paper Table 3).
# 'layers:N' freezes transformer layers 0…N-1; 'all' is the whole encoder including the
# positional convolution and the final layer norm.
FREEZE_PRESETS = {
    "none": (),
    "conv": ("conv",),
    "conv+projection": ("conv", "projection"),
    "paper": ("conv", "projection", "layers:2"),
    **{f"layers:{n}": ("conv", "projection", f"layers:{n}") for n in (4, 6, 8, 10, 11)},
    "all": ("conv", "projection", "all"),
}


def tiny_config():
    """A tiny, randomly initialised HuBERT: 50 fps like the real one, trains in milliseconds.
    Never mistakable for the pretrained model: its name says so."""
    from transformers import HubertConfig

    cfg = HubertConfig(hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=64,
                       conv_dim=(32,) * 7, num_conv_pos_embeddings=16, num_conv_pos_embedding_groups=4,
                       mask_time_prob=0.0)
    cfg.name_or_path = "fxh-tiny-hubert (randomly initialised, NOT pretrained)"
    return cfg


def base_config():
    """hubert-base-ls960's architecture (transformers' HubertConfig defaults are that model's:
    768-d, 12 layers, 7 conv layers of 512 with group norm, SpecAugment time masking 0.05)."""
    from transformers import HubertConfig

    return HubertConfig()


def load_encoder(spec: str, config_only: bool = False):
    """A ``transformers.HubertModel`` from a hub id, a local directory in transformers format, or
    'tiny'. With ``config_only`` the architecture is built with random weights (no download; the
    default id uses the built-in base config)."""
    from transformers import HubertConfig, HubertModel

    if spec == TINY:
        return HubertModel(tiny_config())
    if config_only and spec == DEFAULT_ENCODER:
        return HubertModel(base_config())
    if spec.startswith((os.sep, ".", "~")) and not os.path.isdir(os.path.expanduser(spec)):
        raise EncoderError(f"{spec}: no such encoder folder (a local directory in transformers format, "
                           "HubertModel.save_pretrained; or a hub id such as facebook/hubert-base-ls960)")
    try:
        if config_only:
            return HubertModel(_from_hub(HubertConfig.from_pretrained, spec))
        return _from_hub(HubertModel.from_pretrained, spec)
    except (OSError, ValueError) as exc:
        where = "local directory" if os.path.isdir(spec) else "hub id"
        raise EncoderError(
            f"cannot load HuBERT encoder {spec!r} ({where}): {str(exc).splitlines()[0][:160]}. Provide the weights "
            f"as a local directory in transformers format (HubertModel.save_pretrained), e.g. --encoder "
            f"/models/hubert-base-ls960, or use --encoder tiny for a randomly initialised test encoder") from None


def _from_hub(load, spec: str):
    """``load(spec)`` (a transformers ``from_pretrained``) from the local cache or folder where it
    is there; otherwise, unless the hub is off (HF_HUB_OFFLINE), from the hub once one quick request
    (``HUB_TIMEOUT_S``, no retries) has found it reachable: an unreachable hub is an EncoderError
    at once, not half a minute of the hub client's retries."""
    from huggingface_hub import constants

    try:
        with _quiet_loading():
            return load(spec, local_files_only=True)
    except OSError:  # not in the cache (nor a local folder)
        pass
    if not constants.HF_HUB_OFFLINE and not os.path.isdir(spec):
        _check_reachable(constants.ENDPOINT, spec)
    return load(spec)  # a download: the hub's bars show it


@contextlib.contextmanager
def _quiet_loading():
    """Without transformers' bars (and the hub's, which it turns off with its own) while a model is
    loaded from a folder or the cache: fractions of a second, and --quiet means no bar."""
    from transformers.utils import logging as hf_logging

    shown = hf_logging.is_progress_bar_enabled()
    hf_logging.disable_progress_bar()
    try:
        yield
    finally:
        if shown:
            hf_logging.enable_progress_bar()


def _check_reachable(endpoint: str, spec: str) -> None:
    """Raise EncoderError unless ``endpoint`` answers (any HTTP status) within ``HUB_TIMEOUT_S``."""
    import urllib.error
    import urllib.request

    try:
        urllib.request.urlopen(urllib.request.Request(f"{endpoint}/api/models/{spec}", method="HEAD"),
                               timeout=HUB_TIMEOUT_S).close()
    except urllib.error.HTTPError:  # an answer: the hub is there, and from_pretrained says what it refuses
        pass
    except OSError as exc:  # URLError, a timeout, a refused connection
        reason = getattr(exc, "reason", exc)
        raise EncoderError(f"cannot fetch HuBERT encoder {spec!r}: the hub {endpoint} cannot be reached ({reason}) "
                           "and it is not in the local cache; pass --encoder FOLDER, a local directory in "
                           "transformers format (HubertModel.save_pretrained), or --encoder tiny for a randomly "
                           "initialised test encoder") from None


def freeze(encoder, preset: str) -> None:
    """Set ``requires_grad`` per the preset (see FREEZE_PRESETS)."""
    if preset not in FREEZE_PRESETS:
        raise UsageError(f"unknown freeze preset {preset!r}; choose one of {', '.join(FREEZE_PRESETS)}")
    parts = FREEZE_PRESETS[preset]
    for p in encoder.parameters():
        p.requires_grad = True
    for part in parts:
        if part == "conv":
            encoder.feature_extractor._freeze_parameters()  # freeze_feature_encoder() raises on HuBERT
        elif part == "projection":
            _off(encoder.feature_projection)
        elif part == "all":
            _off(encoder.encoder)
        else:
            for layer in encoder.encoder.layers[: int(part.split(":")[1])]:
                _off(layer)


def _off(module) -> None:
    for p in module.parameters():
        p.requires_grad = False


def legacy_key(key: str) -> str:
    """Map transformers-4.7 HuBERT state-dict names to today's: the positional convolution's weight
    norm was stored as ``weight_g``/``weight_v``, now a parametrization (``original0``/``original1``)."""
    return (key.replace("pos_conv_embed.conv.weight_g", "pos_conv_embed.conv.parametrizations.weight.original0")
               .replace("pos_conv_embed.conv.weight_v", "pos_conv_embed.conv.parametrizations.weight.original1"))
