import numpy as np
import pytest
from kit import wav_bytes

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
