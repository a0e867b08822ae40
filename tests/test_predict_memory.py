"""Offline prediction (fxh_model.inference.predict.predict_file) in flat memory: two passes over the file, a
block at a time, give the frames of the old way (the recording decoded whole, standardised as one
array, then the windows), and a 20 min recording raises the peak RSS by a few MiB where holding it
the old way takes hundreds."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

import soundfile as sf  # noqa: E402
from model_kit import V, model_with, one_torch_thread  # noqa: E402

from fxh_data.assets import SPEECH_WAV  # noqa: E402
from fxh_data.errors import InputError  # noqa: E402
from fxh_data.io.audio import decode_audio  # noqa: E402
from fxh_data.prepare.normalize import SubjectStats  # noqa: E402
from fxh_model.inference import predict  # noqa: E402
from fxh_model.inference.predict import predict_file  # noqa: E402
from fxh_model.network.facexhubert import emotion_input, one_hot  # noqa: E402

FPS, SPF = 25, 640  # the model's frame rate; 16 kHz samples per frame
WINDOW_S, CONTEXT_S = 1.0, 0.4  # 25 frames a window, 10 of context: several windows in a few seconds
STATS = SubjectStats("faceXhubert", np.array([1.0, -2.0, 700.0]), np.array([3.0, 3.0, 3.0]))
TEMPLATE = np.random.default_rng(0).normal(size=(V, 3)).astype(np.float32)
# one float32 ulp of the largest coordinate (6.1e-5 mm at 700 mm): the moments, summed per block here
# and over the whole array there, may round their last float64 bit apart
ATOL_MM = float(np.spacing(np.float32(np.abs(STATS.mean).max() + 10 * STATS.scale.max())))



one_thread = pytest.fixture(scope="module", autouse=True)(one_torch_thread)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """name → wav: 16 kHz mono float (78.47 frames: the fxh alignment cuts 302 samples), 44.1 kHz
    stereo PCM_16 (resampled to 75.7 frames: padded), and 0.7 s, shorter than one window."""
    folder = tmp_path_factory.mktemp("rec")
    speech, rate = sf.read(SPEECH_WAV, dtype="float64")
    with open(SPEECH_WAV, "rb") as f:
        at16k = decode_audio(f.read(), SPEECH_WAV)[0]
    piece = speech[:3 * rate + 1234]
    made = {"16k": (at16k[8000:8000 + 3 * 16000 + 2222], 16000, "FLOAT"),
            "44k1-stereo": (np.stack([piece, 0.5 * piece[::-1]], axis=1), rate, "PCM_16"),
            "short": (at16k[:11_300], 16000, "FLOAT")}
    paths = {}
    for name, (samples, sr, subtype) in made.items():
        paths[name] = str(folder / f"{name}.wav")
        sf.write(paths[name], samples, sr, subtype=subtype)
    return paths


def the_old_way(model, path: str) -> np.ndarray:
    """What predict_file computed before it streamed: decode the whole file, pad or cut to the
    frames' own samples (fxh), standardise the whole array in float64, then the windows."""
    with open(path, "rb") as f:
        samples = decode_audio(f.read(), path)[0]
    frames = max(1, round(len(samples) / SPF))
    if model.cfg.alignment == "fxh":
        samples = np.pad(samples, (0, max(0, frames * SPF - len(samples))))[:frames * SPF]
    x = samples.astype(np.float64)
    x = ((x - x.mean()) / np.sqrt(x.var() + 1e-7)).astype(np.float32)
    window, context = round(WINDOW_S * FPS), round(CONTEXT_S * FPS)
    cond, tmpl = one_hot(1, 2), torch.from_numpy(TEMPLATE)[None]
    emo = emotion_input(model.cfg.emotions, model.cfg.intensities, 0, None)
    out, state = [], None
    with torch.no_grad():
        for start in range(0, frames, window):
            stop = min(frames, start + window)
            lo, hi = max(0, start - context), min(frames, stop + context)
            seg = torch.from_numpy(x[lo * SPF:len(x) if hi == frames else hi * SPF])[None]
            verts, state = model.decode(model.features(seg, hi - lo)[:, start - lo:stop - lo], cond, emo, tmpl, state)
            out.append(verts[0].numpy().astype(np.float64) * STATS.scale + STATS.mean)
    return np.concatenate(out)


@pytest.mark.parametrize("alignment", ["fxh", "upstream"])
@pytest.mark.parametrize("name, frames", [("16k", 78), ("44k1-stereo", 76), ("short", 18)])
def test_two_passes_give_the_old_ways_frames(recordings, alignment, name, frames, tmp_path):
    m = model_with(alignment)
    out = str(tmp_path / "p.npy")
    r = predict_file(m, recordings[name], out, TEMPLATE, STATS, 1, 0, window_s=WINDOW_S, context_s=CONTEXT_S)
    got, want = np.load(out), the_old_way(m, recordings[name]).astype(np.float32)
    assert got.shape == want.shape == (frames, V, 3) and got.dtype == np.float32 and r["frames"] == frames
    np.testing.assert_allclose(got, want, rtol=0, atol=ATOL_MM)
    assert np.abs(want - (TEMPLATE * STATS.scale + STATS.mean)).max() > 0.05  # the decoder moves the face
    assert r["audio"] == {"16k": {"sample_rate": 16000, "channels": 1, "samples": 50222},
                          "44k1-stereo": {"sample_rate": 44100, "channels": 2, "samples": 133534},
                          "short": {"sample_rate": 16000, "channels": 1, "samples": 11300}}[name]
    assert sorted(os.listdir(tmp_path)) == ["p.npy"]


def test_pass_one_has_the_moments_of_the_samples_the_model_sees(recordings):
    """Count, mean and variance of the 16 kHz samples padded or cut to the frames' own (fxh) or as
    they are (upstream), against numpy over the whole array."""
    samples = decode_audio(Path(recordings["44k1-stereo"]).read_bytes(), "x")[0].astype(np.float64)
    for alignment, seen in (("fxh", np.pad(samples, (0, 76 * SPF - len(samples)))), ("upstream", samples)):
        moments, frames, info = predict.recording_moments(model_with(alignment), recordings["44k1-stereo"])
        assert (moments.count, frames, info.samples) == (len(seen), 76, 133534)
        assert moments.mean == pytest.approx(seen.mean(), rel=1e-12, abs=1e-15)
        assert moments.var == pytest.approx(seen.var(), rel=1e-12)
    cut = decode_audio(Path(recordings["16k"]).read_bytes(), "x")[0][:78 * SPF].astype(np.float64)
    moments = predict.recording_moments(model_with("fxh"), recordings["16k"])[0]
    assert moments.count == 49920 and moments.var == pytest.approx(cut.var(), rel=1e-12)


def test_a_pipe_is_refused_in_one_line(tmp_path):
    fifo = str(tmp_path / "live.wav")
    os.mkfifo(fifo)
    with pytest.raises(InputError) as err:
        predict_file(model_with("fxh"), fifo, str(tmp_path / "p.npy"), TEMPLATE, STATS, 0, 0)
    assert str(err.value) == (f"{fifo}: not a regular file: offline prediction reads the recording twice "
                              "(save it to a file, or use --stream)")
    assert sorted(os.listdir(tmp_path)) == ["live.wav"]


def test_an_unreadable_file_gets_todays_message(tmp_path):
    bad = tmp_path / "bad.wav"
    bad.write_bytes(b"RIFF\x10\x00\x00\x00WAVEnot audio")
    with pytest.raises(InputError) as err:
        predict_file(model_with("fxh"), str(bad), str(tmp_path / "p.npy"), TEMPLATE, STATS, 0, 0)
    assert str(err.value) == f"{bad}: not readable audio: Error in WAV file. No 'data' chunk marker."
    with pytest.raises(InputError) as whole:
        decode_audio(bad.read_bytes(), str(bad))
    assert str(whole.value) == str(err.value)  # what decoding the whole file said
    assert sorted(os.listdir(tmp_path)) == ["bad.wav"]


def test_a_recording_changed_between_the_passes_is_refused(recordings, tmp_path, monkeypatch):
    wav, out = str(tmp_path / "r.wav"), tmp_path / "p.npy"
    samples = sf.read(recordings["16k"])[0]
    sf.write(wav, samples, 16000, subtype="FLOAT")
    out.write_bytes(b"theirs")
    first_pass = predict.recording_moments

    def then_rewritten(*args):
        found = first_pass(*args)
        sf.write(wav, samples[:40_000], 16000, subtype="FLOAT")  # another take saved over it
        return found

    monkeypatch.setattr(predict, "recording_moments", then_rewritten)
    with pytest.raises(InputError, match="^.*r.wav: the recording changed while it was read$"):
        predict_file(model_with("fxh"), wav, str(out), TEMPLATE, STATS, 0, 0)
    assert sorted(os.listdir(tmp_path)) == ["p.npy", "r.wav"] and out.read_bytes() == b"theirs"


PEAK = """
import ctypes, json, sys
import torch
import numpy as np
from fxh_data.io.audio import decode_audio
from fxh_data.prepare.normalize import SubjectStats
from fxh_model.inference.predict import predict_file
from model_kit import model_with

def kib(field):
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith(field + ":"))

def grown(run):
    # freed memory back to the system first, so that each run's peak is its own working set and not
    # a matter of where the allocator happens to reuse blocks a run before it freed (±9 MiB otherwise)
    ctypes.CDLL("libc.so.6").malloc_trim(0)
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # VmHWM := VmRSS now
    base = kib("VmRSS")
    run()
    return (kib("VmHWM") - base) / 1024

def held_the_old_way(wav):
    with open(wav, "rb") as f:
        samples = decode_audio(f.read(), wav)[0]
    x = samples.astype(np.float64)
    return ((x - x.mean()) / np.sqrt(x.var() + 1e-7)).astype(np.float32)

torch.set_num_threads(1)
short, long, out = sys.argv[1:]
model = model_with("fxh")
stats, template = SubjectStats("faceXhubert", np.zeros(3), np.ones(3)), np.zeros((40, 3), np.float32)
predict_file(model, short, out, template, stats, 0, 0)  # first-call allocations, full windows
peaks = {"short_mib": grown(lambda: predict_file(model, short, out, template, stats, 0, 0)),
         "long_mib": grown(lambda: predict_file(model, long, out, template, stats, 0, 0)),
         "frames": len(np.load(out, mmap_mode="r")), "old_mib": grown(lambda: held_the_old_way(long))}
print(json.dumps(peaks))
"""
GROWTH_MIB = 16  # what 20 min may add to 60 s's peak: 1/30 of what merely holding them takes


def write_tone(path: str, seconds: int) -> None:
    """A 16 kHz PCM_16 wav of a tone that changes every second, written a second at a time."""
    with sf.SoundFile(path, "w", 16000, 1, "PCM_16") as f:
        t = np.arange(16000) / 16000
        for s in range(seconds):
            f.write(0.3 * np.sin(2 * np.pi * (150 + s % 50) * t) * (0.6 + 0.4 * np.sin(2 * np.pi * 3 * t)))


def test_twenty_minutes_predict_in_flat_memory(tmp_path):
    """In a fresh process, after a first 60 s prediction (three full 20 s windows): predicting 20 min
    (19.2 M samples, a 37 MiB wav) raises the peak RSS by at most GROWTH_MIB more than 60 s does,
    where merely holding the 20 min as the old predict_file did (decoded float32, its float64 copy,
    the standardised float32; no encoding) takes over 30 times that."""
    if not os.path.exists("/proc/self/clear_refs"):
        pytest.skip("needs Linux's /proc/self/clear_refs to reset the peak RSS")
    short, long = str(tmp_path / "short.wav"), str(tmp_path / "long.wav")
    write_tone(short, 60)
    write_tone(long, 1200)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([os.path.dirname(__file__), os.environ.get("PYTHONPATH", "")])}
    ran = subprocess.run([sys.executable, "-c", textwrap.dedent(PEAK), short, long, str(tmp_path / "p.npy")],
                         capture_output=True, text=True, timeout=300, env=env)
    assert ran.returncode == 0, ran.stderr
    peak = json.loads(ran.stdout)
    assert peak["frames"] == 1200 * FPS
    assert peak["long_mib"] < peak["short_mib"] + GROWTH_MIB and peak["old_mib"] > 30 * GROWTH_MIB, peak
