"""Streaming inference (fxh_model.inference.stream, fxh-predict --stream) with the tiny random encoder and a
seeded random decoder: frame counts, order, exactness against offline prediction, the latency
bound, flat memory."""

import json
import os
import threading

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

import soundfile as sf  # noqa: E402
from kit import wav_bytes  # noqa: E402
from model_kit import V, model_with, one_torch_thread  # noqa: E402

from fxh_data.assets import SPEECH_WAV  # noqa: E402
from fxh_data.io.audio import decode_audio  # noqa: E402
from fxh_data.prepare.normalize import SubjectStats  # noqa: E402
from fxh_model.inference.predict import predict_file  # noqa: E402
from fxh_model.inference.stream import Moments, StreamingPredictor, stream_file, stream_frames  # noqa: E402

SPF = 640  # samples per frame at 25 fps
STATS = SubjectStats("faceXhubert", np.array([1.0, -2.0, 700.0]), np.array([3.0, 3.0, 3.0]))
TEMPLATE = np.random.default_rng(0).normal(size=(V, 3)).astype(np.float32)


one_thread = pytest.fixture(scope="module", autouse=True)(one_torch_thread)


@pytest.fixture(scope="module")
def model():
    return model_with("fxh")


@pytest.fixture(scope="module")
def speech():
    """The speech fixture at 16 kHz, (N,) float32."""
    with open(SPEECH_WAV, "rb") as f:
        return decode_audio(f.read(), SPEECH_WAV)[0]


def offline(model, samples, tmp_path, **windows) -> np.ndarray:
    """predict_file on ``samples`` written losslessly (float wav at 16 kHz)."""
    wav = tmp_path / "offline.wav"
    wav.write_bytes(wav_bytes(samples, 16000, "FLOAT"))
    written = predict_file(model, str(wav), str(tmp_path / "offline.npy"), TEMPLATE, STATS, 1, 0, **windows)
    return np.load(written["npy"])


def offline_moments(model, samples) -> Moments:
    """The moments predict_file standardises with: of the samples padded or cut to the frames' own."""
    frames = max(1, round(len(samples) / SPF))
    if model.cfg.alignment == "fxh":
        samples = np.pad(samples, (0, max(0, frames * SPF - len(samples))))[:frames * SPF]
    return Moments.of(samples)


def pieces(samples, sizes):
    """``samples`` cut into consecutive pieces of the given sizes (cycled), the last one shorter."""
    out, pos, i = [], 0, 0
    while pos < len(samples):
        out.append(samples[pos:pos + sizes[i % len(sizes)]])
        pos += sizes[i % len(sizes)]
        i += 1
    return out


def streamed(model, chunks, **options) -> list[np.ndarray]:
    predictor = StreamingPredictor(model, TEMPLATE, STATS, 1, 0, **options)
    return [predictor.feed(c) for c in chunks] + [predictor.finish()]


# pieces fed: single samples, ragged ones, one beyond the recording; chunks: one frame, 9 frames, the recording and more
@pytest.mark.parametrize("n, sizes, chunk_s", [
    (400, [1], 0.04), (639, [1], 0.36), (640 * 7 + 319, [97, 1500, 3], 0.04), (640 * 7 + 320, [1], 0.36),
    (640 * 7 + 321, [10_000], 0.04), (16_000, [1], 5.0), (37_123, [97, 1500, 3], 0.36), (37_123, [50_000], 5.0)])
def test_frame_count_equals_offline_for_any_length_and_chunking(model, speech, n, sizes, chunk_s):
    out = streamed(model, pieces(speech[16000:16000 + n], sizes), chunk_s=chunk_s, lookahead_s=0.2, context_s=0.3)
    assert sum(len(o) for o in out) == max(1, int(round(n * 25 / 16000)))  # offline's count at the model's rate
    assert all(o.dtype == np.float32 and o.shape[1:] == (V, 3) for o in out)


@pytest.mark.parametrize("alignment", ["fxh", "upstream"])
def test_with_lookahead_past_the_recording_it_is_offline_prediction(speech, tmp_path, alignment):
    """All frames come at the end, each once and in order: those of one offline pass over the whole
    recording (standardised with the same moments), whatever the chunking."""
    m = model_with(alignment)
    samples = speech[8000:8000 + 20_123]
    want = offline(m, samples, tmp_path)
    assert want.shape == (max(1, round(len(samples) / SPF)), V, 3)
    for sizes in ([1], [313, 4000]):
        out = streamed(m, pieces(samples, sizes), chunk_s=0.2, lookahead_s=10.0, context_s=10.0,
                       moments=offline_moments(m, samples))
        assert all(len(o) == 0 for o in out[:-1])
        np.testing.assert_allclose(out[-1], want, rtol=0, atol=1e-5)
    assert np.abs(want - (TEMPLATE * STATS.scale + STATS.mean)).max() > 0.05  # the decoder moves the face


@pytest.mark.parametrize("alignment", ["fxh", "upstream"])
def test_chunks_with_the_offline_context_are_the_offline_windows(speech, tmp_path, alignment):
    """chunk = offline window, look-ahead = context = offline context: the same encoder views and
    the same GRU steps as predict_file's windows, so the same frames, while they stream."""
    m = model_with(alignment)
    samples = speech[:3 * 16000 + 2222]
    want = offline(m, samples, tmp_path, window_s=1.0, context_s=0.4)
    out = streamed(m, pieces(samples, [1111]), chunk_s=1.0, lookahead_s=0.4, context_s=0.4,
                   moments=offline_moments(m, samples))
    assert sum(len(o) for o in out[:-1]) >= len(want) - 25 - 10 - 1  # most came before the end
    np.testing.assert_allclose(np.concatenate(out), want, rtol=0, atol=1e-5)


def test_output_does_not_depend_on_how_the_audio_is_cut(model, speech):
    """Running moments are taken to each view's end, not to what happened to have arrived."""
    samples = speech[:2 * 16000]
    options = dict(chunk_s=0.4, lookahead_s=0.12, context_s=0.5)
    one = np.concatenate(streamed(model, [samples], **options))
    for sizes in ([1], [333, 2, 5000]):
        assert np.array_equal(np.concatenate(streamed(model, pieces(samples, sizes), **options)), one)
    assert np.array_equal(np.concatenate(list(stream_frames(model, pieces(samples, [640]), TEMPLATE, STATS, 1, 0,
                                                            **options))), one)


def test_the_readme_example_runs_as_written(model, speech):
    from readme_code import readme_python

    pieces_ = pieces(speech[:2 * 16000 + 99], [700, 1234])
    ns = {"model": model, "template": TEMPLATE, "stats": STATS, "pieces": pieces_}
    exec(readme_python("Streaming inference"), ns)
    assert sum(len(f) for f in ns["frames"]) == round((2 * 16000 + 99) / SPF) and all(len(r) for r in ns["ready"])
    assert np.array_equal(np.concatenate(ns["frames"]), np.concatenate(ns["ready"]))


def test_running_moments_are_those_of_everything_so_far():
    rng = np.random.default_rng(3)
    x = (rng.normal(0.3, 0.2, 50_000) ** 3).astype(np.float32)
    m = Moments()
    for piece in pieces(x, [1, 17, 4096, 999]):
        m.add(piece)
    assert m.count == len(x)
    assert m.mean == pytest.approx(x.astype(np.float64).mean(), rel=1e-12)
    assert m.var == pytest.approx(x.astype(np.float64).var(), rel=1e-12)
    expected = ((x.astype(np.float64) - x.mean(dtype=np.float64)) / np.sqrt(x.var(dtype=np.float64) + 1e-7))
    np.testing.assert_allclose(m.standardise(x), expected.astype(np.float32), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("chunk_s, lookahead_s", [(0.04, 0.5), (0.2, 0.12), (0.6, 0.0)])
def test_a_frame_comes_out_within_chunk_plus_lookahead_after_its_audio(model, speech, chunk_s, lookahead_s):
    """After each 10 ms of audio: every frame whose audio ended chunk + look-ahead ago is out, none
    is out before its look-ahead (and one frame more) has arrived, and the bound is reached."""
    chunk, look = max(1, int(chunk_s * 25)), int(lookahead_s * 25)
    predictor = StreamingPredictor(model, TEMPLATE, STATS, 0, 0, chunk_s=chunk_s, lookahead_s=lookahead_s,
                                   context_s=0.3)
    assert predictor.latency_s == pytest.approx((chunk + look) / 25)
    received = emitted = worst = 0
    for piece in pieces(speech[:40 * SPF], [160]):
        emitted += len(predictor.feed(piece))
        received += len(piece)
        heard = received // SPF  # frames whose own audio has fully arrived
        assert heard - (chunk + look) <= emitted <= max(0, heard - look - 1), (received, emitted)
        worst = max(worst, heard - emitted)
    assert worst == chunk + look
    assert emitted + len(predictor.finish()) == 40


def test_stream_file_writes_the_frames_of_the_resampled_recording(model, speech, tmp_path):
    """The 44.1 kHz fixture read a block at a time and resampled by one soxr stream: the frames of
    the same samples streamed from memory, in a .npy of offline's shape; the temporary file gone."""
    out = str(tmp_path / "s.npy")
    r = stream_file(model, SPEECH_WAV, out, TEMPLATE, STATS, 1, 0, chunk_s=0.48, lookahead_s=0.28)
    got = np.load(out)
    assert got.shape == (288, V, 3) and got.dtype == np.float32  # 11.52 s at 25 fps, offline's 288
    assert r["frames"] == 288 and r["audio"] == {"sample_rate": 44100, "channels": 1,
                                                  "samples": sf.info(SPEECH_WAV).frames}
    assert r["stream"] == {"chunk_s": 0.48, "lookahead_s": 0.28, "context_s": 2.0, "latency_s": (12 + 7) / 25}
    want = np.concatenate(streamed(model, [speech], chunk_s=0.48, lookahead_s=0.28))
    assert np.array_equal(got, want)
    assert sorted(os.listdir(tmp_path)) == ["s.npy"]


def test_bad_use_is_refused_in_one_line(model):
    for options in ({"chunk_s": 0}, {"lookahead_s": -1}, {"context_s": float("nan")}):
        with pytest.raises(ValueError, match="must be a finite number of seconds"):
            StreamingPredictor(model, TEMPLATE, STATS, 0, 0, **options)
    p = StreamingPredictor(model, TEMPLATE, STATS, 0, 0)
    with pytest.raises(ValueError, match="mono samples, not an array of shape"):
        p.feed(np.zeros((10, 2), np.float32))
    with pytest.raises(ValueError, match="non-finite"):
        p.feed(np.array([0.1, np.inf], np.float32))
    with pytest.raises(ValueError, match="no audio was fed"):
        p.finish()
    with pytest.raises(ValueError, match="stream has ended"):
        p.feed(np.zeros(10, np.float32))


def test_a_recording_refused_at_its_end_leaves_nothing(model, tmp_path):
    """Silence is only known once all of it is read, after frames were written: the temporary .npy
    goes, ``out`` stays as it was."""
    from fxh_data.errors import InputError

    silent = tmp_path / "silent.wav"
    silent.write_bytes(wav_bytes(np.zeros(3 * 16000), 16000))
    out = tmp_path / "s.npy"
    out.write_bytes(b"theirs")
    with pytest.raises(InputError, match="silent"):
        stream_file(model, str(silent), str(out), TEMPLATE, STATS, 0, 0, chunk_s=0.2, lookahead_s=0.1)
    assert sorted(os.listdir(tmp_path)) == ["s.npy", "silent.wav"] and out.read_bytes() == b"theirs"


def test_ten_minutes_stream_in_flat_memory(model, tmp_path):
    """10 min of audio (a 19 MB wav) through the file path: the process grows by less than 20 MB
    at its peak, where holding the decoded recording alone would take 38 MB (and a float64 copy of
    it, 115 MB: what predict_file held before it read in blocks too)."""
    psutil = pytest.importorskip("psutil")
    wav = str(tmp_path / "long.wav")
    rate, seconds = 16000, 600
    with sf.SoundFile(wav, "w", rate, 1, "PCM_16") as f:  # written a second at a time: no big array here
        t = np.arange(rate) / rate
        for s in range(seconds):
            f.write(0.3 * np.sin(2 * np.pi * (150 + s % 50) * t) * (0.6 + 0.4 * np.sin(2 * np.pi * 3 * t)))
    stream_file(model, SPEECH_WAV, str(tmp_path / "warm.npy"), TEMPLATE, STATS, 0, 0)  # first-call allocations
    proc, peak, done = psutil.Process(), [0], threading.Event()
    base = proc.memory_info().rss

    def watch():
        while not done.wait(0.005):
            peak[0] = max(peak[0], proc.memory_info().rss)

    watcher = threading.Thread(target=watch)
    watcher.start()
    try:
        r = stream_file(model, wav, str(tmp_path / "long.npy"), TEMPLATE, STATS, 0, 0, chunk_s=4.0, context_s=0.5)
    finally:
        done.set()
        watcher.join()
    assert r["frames"] == seconds * 25 and np.load(str(tmp_path / "long.npy"), mmap_mode="r").shape == (15000, V, 3)
    assert (peak[0] - base) / 2**20 < 20, f"peak RSS grew {(peak[0] - base) / 2**20:.1f} MiB"


@pytest.fixture(scope="module")
def run(prepared, tmp_path_factory):
    from fxh_model.training.trainer import TrainOptions, train

    out = str(tmp_path_factory.mktemp("run") / "run")
    train(prepared, out, TrainOptions(epochs=1, encoder="tiny", lr=1e-3, freeze="conv", progress=False))
    return out


def test_fxh_predict_stream_writes_offlines_shape(run, tmp_path, capsys):
    from fxh_cli.predict import main as predict_main

    off, live = str(tmp_path / "off.npy"), str(tmp_path / "live.npy")
    assert predict_main([run, SPEECH_WAV, "-o", off, "--subject", "F3", "--quiet"]) == 0
    capsys.readouterr()
    assert predict_main([run, SPEECH_WAV, "-o", live, "--subject", "F3", "--stream", "--chunk-s", "0.4",
                         "--lookahead-s", "0.2", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["stream"] == {"chunk_s": 0.4, "lookahead_s": 0.2, "context_s": 2.0, "latency_s": 0.6}
    assert np.load(live).shape == np.load(off).shape == (288, 23370, 3) and r["frames"] == 288
    for options, line in ((["--lookahead-s", "0.2"], "--chunk-s and --lookahead-s go with --stream"),
                          (["--stream", "--chunk-s", "0"], "argument --chunk-s: '0' must be a number above 0 and at "
                                                           "most 60")):
        with pytest.raises(SystemExit) as exit_:
            predict_main([run, SPEECH_WAV, "-o", str(tmp_path / "x.npy"), *options])
        assert exit_.value.code == 2
        assert capsys.readouterr().err == f"fxh-predict: error: {line} (see fxh-predict --help)\n"
    assert sorted(os.listdir(tmp_path)) == ["live.npy", "off.npy"]


def test_the_seconds_reported_are_those_used_and_bad_indices_are_refused(model):
    fps = model.cfg.output_fps
    p = StreamingPredictor(model, TEMPLATE, STATS, 0, 0, chunk_s=0.001, lookahead_s=0.01, context_s=1.0)
    assert (p.chunk_s, p.lookahead_s, p.context_s) == (1 / fps, 0.0, 25 / fps)  # a chunk is at least one frame
    assert p.latency_s == 1 / fps
    for condition, emotion, words in ((len(model.cfg.subjects), 0, "condition"), (0, 7, "emotion"),
                                      (-1, 0, "condition")):
        with pytest.raises(ValueError, match=f"^{words} "):
            StreamingPredictor(model, TEMPLATE, STATS, condition, emotion)


def test_fxh_predict_stream_reads_the_recording_from_a_pipe(run, tmp_path, capsys):
    """The README's promise: `--stream` reads a pipe (`-`, /dev/stdin, a FIFO) once, to the frames
    of the file itself; without --stream, or from flac, or a device, one line."""
    import subprocess
    import sys

    from fxh_cli.predict import main as predict_main

    exe = os.path.join(os.path.dirname(sys.executable), "fxh-predict")
    args = ["--subject", "F3", "--stream", "--quiet"]
    assert predict_main([run, SPEECH_WAV, "-o", str(tmp_path / "file.npy"), *args]) == 0
    expected = np.load(tmp_path / "file.npy")
    outs = {}
    for name in (SPEECH_WAV, "-", "/dev/stdin"):  # in processes of their own (their torch threads: their rounding)
        outs[name] = str(tmp_path / f"pipe{len(outs)}.npy")
        cat = subprocess.Popen(["cat", SPEECH_WAV if name != SPEECH_WAV else os.devnull], stdout=subprocess.PIPE)
        r = subprocess.run([exe, run, name, "-o", outs[name], *args], stdin=cat.stdout, capture_output=True,
                           text=True, timeout=120)
        cat.stdout.close()
        assert cat.wait() == 0 and r.returncode == 0 and r.stderr == "", (name, r.stderr)
    assert np.array_equal(np.load(outs["-"]), np.load(outs[SPEECH_WAV]))
    assert np.array_equal(np.load(outs["/dev/stdin"]), np.load(outs[SPEECH_WAV]))
    fifo = str(tmp_path / "fifo")
    os.mkfifo(fifo)
    writer = threading.Thread(target=lambda: open(fifo, "wb").write(open(SPEECH_WAV, "rb").read()))
    writer.start()
    assert predict_main([run, fifo, "-o", str(tmp_path / "fifo.npy"), *args]) == 0
    writer.join()
    assert np.array_equal(np.load(tmp_path / "fifo.npy"), expected)
    capsys.readouterr()
    flac = tmp_path / "speech.flac"
    sf.write(str(flac), sf.read(SPEECH_WAV)[0], 44100)
    refusals = [(["-"], "fxh-predict: error: -: no such recording (a wav or flac file; a pipe or - (the standard "
                        "input) with --stream)", None),
                (["-", "--stream"], "fxh-predict: error: -: not readable audio: ", flac),
                (["/dev/zero", "--stream"], "fxh-predict: error: /dev/zero: no such recording (a wav or flac file)",
                 None)]
    for extra, line, stdin in refusals:
        with open(stdin or os.devnull, "rb") as f:
            cat = subprocess.Popen(["cat"], stdin=f, stdout=subprocess.PIPE)
            r = subprocess.run([exe, run, extra[0], "-o", str(tmp_path / "no.npy"), "--subject", "F3", "--quiet",
                                *extra[1:]], stdin=cat.stdout, capture_output=True, text=True, timeout=120)
            cat.stdout.close()
            cat.wait()
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith(line), (extra, r.stderr)
        if stdin:
            assert lines[0].endswith("(from a pipe libsndfile reads wav, not flac: save it to a file)"), lines[0]
    assert not os.path.exists(tmp_path / "no.npy")
