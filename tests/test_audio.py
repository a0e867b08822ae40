
import io
import struct

import numpy as np
import pytest
import soxr
from hypothesis import example, given
from hypothesis import strategies as st
from kit import (
    FUZZ,
    mutated,
    noise_audio,
    outcome,
    wav_bytes,
    wav_claiming_rate,
)

from fxh_data.errors import InputError
from fxh_data.io.audio import decode_audio


def test_16k_pcm16_is_passed_through_exactly():
    x = (np.random.default_rng(0).uniform(-1, 1, 16000) * 32767).astype(np.int16)
    out, info = decode_audio(wav_bytes(x, 16000), "a.wav")
    np.testing.assert_array_equal(out, (x / 32768.0).astype(np.float32))
    assert (info.sample_rate, info.channels, info.samples) == (16000, 1, 16000)


@pytest.mark.parametrize("rate", [8000, 22050, 44100, 48000, 96000])
@pytest.mark.parametrize("subtype", ["PCM_U8", "PCM_16", "PCM_24", "FLOAT"])
def test_any_rate_and_width_resamples_to_16k_preserving_the_tone(rate, subtype):
    secs, freq = 1.0, 440.0
    t = np.arange(int(secs * rate)) / rate
    x = 0.5 * np.sin(2 * np.pi * freq * t)
    out, info = decode_audio(wav_bytes(x, rate, subtype), "a.wav")
    assert abs(len(out) - 16000) <= 1 and out.dtype == np.float32
    spectrum = np.abs(np.fft.rfft(out * np.hanning(len(out))))
    assert np.fft.rfftfreq(len(out), 1 / 16000)[spectrum.argmax()] == pytest.approx(freq, abs=2)
    assert np.abs(out[2000:-2000]).max() == pytest.approx(0.5, abs=0.02)


@pytest.mark.parametrize("channels", [2, 6])
def test_channels_are_averaged(channels):
    x = np.zeros((16000, channels))
    x[:, 0] = 0.6
    out, info = decode_audio(wav_bytes(x, 16000, "FLOAT"), "a.wav")
    assert info.channels == channels
    np.testing.assert_allclose(out, 0.6 / channels, atol=1e-7)


@pytest.mark.parametrize("data, reason", [(b"RIFF\x00\x00not audio at all", "unreadable"),
                                          (wav_bytes(np.zeros(0), 16000), "unreadable"),
                                          (wav_bytes(np.full(300, 0.1), 16000), "audio_too_short"),
                                          (wav_bytes(np.zeros(8000), 16000), "silent_audio")])
def test_bad_audio_is_an_input_error(data, reason):
    with pytest.raises(InputError) as e:
        decode_audio(data, "rest.tgz:audio/F1_01_cut.wav")
    assert e.value.reason == reason and str(e.value).startswith("rest.tgz:audio/F1_01_cut.wav: ")


@pytest.mark.parametrize("rate, accepted", [(10, False), (999, False), (1000, True), (768_000, True),
                                            (768_001, False), (1_000_000, False)])
def test_sample_rates_outside_the_documented_range_are_refused(rate, accepted):
    from fxh_data.io.audio import MAX_RATE, MIN_RATE, decode_audio

    assert (MIN_RATE, MAX_RATE) == (1000, 768_000)
    try:
        samples, info = decode_audio(wav_claiming_rate(rate), "rest.tgz:audio/F1_01_cut.wav")
    except InputError as exc:
        assert not accepted and exc.reason == "unreadable" and f"sample rate {rate} Hz" in exc.message
    else:
        assert accepted and info.sample_rate == rate and len(samples) == round(45000 * 16000 / rate)


# --- audio ------------------------------------------------------------------------------------
WAVS = {(rate, subtype, channels): wav_bytes(np.column_stack([noise_audio(0.05, rate)] * channels), rate, subtype)
        for rate, subtype, channels in ((16000, "PCM_16", 1), (8000, "PCM_U8", 2), (44100, "FLOAT", 1))}


@st.composite
def mutated_wav(draw) -> bytes:
    """A valid wav whose header fields (the first 64 bytes) are overwritten with any 8-, 16- or
    32-bit numbers, then mutated bytes."""
    data = bytearray(WAVS[draw(st.sampled_from(sorted(WAVS)))])
    for _ in range(draw(st.integers(0, 3))):
        width = draw(st.sampled_from([1, 2, 4]))
        pos = draw(st.integers(0, 64 - width))
        data[pos:pos + width] = draw(st.integers(0, 256**width - 1)).to_bytes(width, "little")
    return draw(mutated(bytes(data), max_ops=2))


@FUZZ
@given(mutated_wav())
@example(bytearray(WAVS[(16000, "PCM_16", 1)][:24]) + struct.pack("<II", 10, 20) + WAVS[(16000, "PCM_16", 1)][32:])
def test_decode_audio(data):
    got = outcome(decode_audio, bytes(data), "a.wav")
    if isinstance(got, InputError):
        return
    samples, info = got
    assert samples.dtype == np.float32 and samples.ndim == 1 and len(samples) >= 400 and np.isfinite(samples).all()
    assert 1_000 <= info.sample_rate <= 768_000


@pytest.mark.parametrize("key", sorted(WAVS))
def test_valid_wavs_decode_exactly(key):
    rate = key[0]
    samples, info = outcome(decode_audio, WAVS[key], "a.wav")
    import soundfile as sf

    x = sf.read(io.BytesIO(WAVS[key]), dtype="float64", always_2d=True)[0].mean(axis=1)
    expected = x if rate == 16000 else soxr.resample(x, rate, 16000, quality="VHQ")
    np.testing.assert_array_equal(samples, expected.astype(np.float32))
    assert (info.sample_rate, info.channels, info.samples) == (rate, key[2], len(x))
