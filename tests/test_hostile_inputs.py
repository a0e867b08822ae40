"""Hostile inputs: headers that lie about sizes, counts and rates, gzip bombs, malformed PAX
records. Each is prepared beside a good corpus by ``fxh-data prepare`` in a child process
limited to 1 GiB of address space: the child must finish in time with exit status 0, the good
sequences written, the hostile input named in one line with its reason. Every input is built
here; the peak memory and wall time of each case are printed (``pytest -s``)."""

import gzip
import io
import json
import os
import resource
import shutil
import signal
import struct
import subprocess
import sys
import tarfile

import numpy as np
import pytest
from kit import frames_around, noise_audio, obj_bytes, small_face, tar_bytes, vl_bytes, wav_bytes, write_tgz

from fxh_data.errors import InputError
from fxh_data.io import archive
from fxh_data.io.archive import iter_tar_bytes

ADDRESS_SPACE = 1 << 30  # bytes: the child's whole virtual memory (RLIMIT_AS)
PEAK_RSS_BOUND = 256 << 20  # bytes of resident memory any case may reach (the good corpus alone: ~50 MB)
WALL_BOUND_S = 60  # seconds a case may take (the slowest, the gzip bomb, inflates 6 GiB in ~2 s)
TEMPLATE, FACES = small_face()
T = 10  # frames of a good sequence (0.4 s at 25 fps)


def frames_tar(t=T, seed=1, names=None):
    """A sequence tar of ``t`` good frames (member names ``frame_NNN.vl`` unless given)."""
    frames = frames_around(TEMPLATE, t, seed=seed)
    names = names or [f"frame_{i + 1:03d}.vl" for i in range(t)]
    return tar_bytes({n: vl_bytes(f) for n, f in zip(names, frames, strict=True)})


def audio_for(t=T, rate=44100):
    return wav_bytes(noise_audio(t / 25 + 0.02, rate), rate)


def raw_members(members: dict[str, bytes]) -> bytes:
    """Headers and padded data of ustar members, without the end-of-archive blocks."""
    out = b""
    for name, data in members.items():
        info = tarfile.TarInfo(name)
        info.size = len(data)
        out += info.tobuf(tarfile.USTAR_FORMAT) + data + bytes(-len(data) % 512)
    return out


def end_blocks() -> bytes:
    return bytes(1024)


def claiming(name: str, size: int, fmt: int) -> bytes:
    """A header for ``name`` claiming ``size`` bytes (GNU base-256 or a PAX 'size' record), then 4 KB."""
    info = tarfile.TarInfo(name)
    info.size = size
    return info.tobuf(fmt, "utf-8", "surrogateescape") + bytes(4096)


def pax_header(records: bytes) -> bytes:
    """A PAX extended header block carrying ``records`` as they are, malformed or not."""
    info = tarfile.TarInfo("././@PaxHeader")
    info.type = tarfile.XHDTYPE
    info.size = len(records)
    return info.tobuf(tarfile.USTAR_FORMAT) + records + bytes(-len(records) % 512)


def gzip_bomb(claimed: int, after: dict[str, bytes]) -> bytes:
    """A tgz whose member faces/F1/03.tar holds ``claimed`` zero bytes (a multiple of 64 MiB),
    followed by ``after``: concatenated gzip members (valid gzip, RFC 1952 §2.2), so that
    building it compresses 64 MiB once."""
    zeros = gzip.compress(bytes(64 << 20), 9)
    head = tarfile.TarInfo("faces/F1/03.tar")
    head.size = claimed
    return (gzip.compress(head.tobuf(tarfile.USTAR_FORMAT)) + zeros * (claimed // (64 << 20))
            + gzip.compress(raw_members(after) + end_blocks()))


def wav_header(rate: int, n_bytes: int, bits: int = 8) -> bytes:
    """A canonical 44-byte mono PCM WAV header, written with struct."""
    block = bits // 8
    return (b"RIFF" + struct.pack("<I", 36 + n_bytes) + b"WAVE" + b"fmt " +
            struct.pack("<IHHIIHH", 16, 1, 1, rate, rate * block, block, bits) + b"data" + struct.pack("<I", n_bytes))


def hour_of_audio() -> bytes:
    """One hour of 8 kHz 8-bit mono: a one-second tone repeated, 28.8 MB."""
    second = (128 + 90 * np.sin(np.arange(8000) * 2 * np.pi * 220 / 8000)).astype(np.uint8).tobytes()
    return wav_header(8000, 3600 * len(second)) + second * 3600


def wav_claiming_rate(rate: int) -> bytes:
    """90 KB of 16 kHz 16-bit audio whose header says ``rate`` Hz."""
    w = bytearray(wav_bytes(noise_audio(45000 / 16000, 16000), 16000))
    w[24:32] = struct.pack("<II", rate, 2 * rate % 2**32)  # sample rate, byte rate
    return bytes(w)


GOOD_F1_04 = {"faces/F1/04.tar": frames_tar(seed=5), "audio/F1_04_cut.wav": audio_for()}
MEMBER_03 = "case.tgz:faces/F1/03.tar"
# case → (case.tgz bytes builder, (source, reason) of the line naming it, sequences also written)
CASES = {
    "member claiming 100 GB (GNU base-256 size)": (
        lambda: gzip.compress(claiming("faces/F1/03.tar", 100 * 10**9, tarfile.GNU_FORMAT)),
        (MEMBER_03, "too_large"), []),
    "member claiming 100 GB (PAX size record)": (
        lambda: gzip.compress(claiming("faces/F1/03.tar", 100 * 10**9, tarfile.PAX_FORMAT)),
        (MEMBER_03, "too_large"), []),
    "gzip bomb: 6 GiB of zeros in 6 MB, then more members": (
        lambda: gzip_bomb(6 << 30, GOOD_F1_04), (MEMBER_03, "too_large"), ["F1_04"]),
    "PAX record of length 0 in a sequence tar": (
        lambda: tar_bytes({"faces/F1/03.tar": pax_header(b"0 path=x\n") + frames_tar(),
                           "audio/F1_03_cut.wav": audio_for()}, gz=True),
        (MEMBER_03, "unreadable"), []),
    "PAX record of length 0 in the archive, after a good sequence": (
        lambda: gzip.compress(raw_members(GOOD_F1_04) + pax_header(b"0 path=x\n") + raw_members(
            {"faces/F1/05.tar": frames_tar()}) + end_blocks()), ("case.tgz", "unreadable"), ["F1_04"]),
    "frame numbered 20000000 beside frame 1": (
        lambda: tar_bytes({"faces/F1/03.tar": frames_tar(2, names=["frame_001.vl", "frame_20000000.vl"]),
                           "audio/F1_03_cut.wav": audio_for(2)}, gz=True),
        (MEMBER_03, "unreadable"), []),
    "wav claiming 10 Hz": (
        lambda: tar_bytes({"faces/F1/03.tar": frames_tar(), "audio/F1_03_cut.wav": wav_claiming_rate(10)}, gz=True),
        ("case.tgz:audio/F1_03_cut.wav", "unreadable"), []),
    "one hour of audio beside a one-second scan": (
        lambda: gzip.compress(tar_bytes({"faces/F1/03.tar": frames_tar(25), "audio/F1_03_cut.wav": hour_of_audio()}),
                              compresslevel=1),
        ("case.tgz:audio/F1_03_cut.wav", "misaligned"), []),
}

# Runs the prepare in a child under the address-space limit and reports that child's own peak
# RSS: RUSAGE_CHILDREN of a fresh process counts that child (and its workers) alone.
_RUNNER = """
import json, resource, subprocess, sys, time
limit, timeout, args = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3:]
def limited():
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
start = time.monotonic()
p = subprocess.run([sys.executable, "-m", "fxh_cli.data", "prepare", *args, "--quiet", "--jobs", "1"],
                   preexec_fn=limited, capture_output=True, text=True, timeout=timeout)
print(json.dumps({"rc": p.returncode, "out": p.stdout + p.stderr, "wall_s": time.monotonic() - start,
                  "peak_rss": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024}))
"""


def prepare_limited(sources: list[str], out: str) -> dict:
    """``fxh-data prepare`` under RLIMIT_AS = ADDRESS_SPACE: {rc, out, wall_s, peak_rss (bytes)}."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", HF_HUB_OFFLINE="1")
    p = subprocess.run([sys.executable, "-c", _RUNNER, str(ADDRESS_SPACE), str(2 * WALL_BOUND_S), *sources, "-o", out],
                       capture_output=True, text=True, env=env, timeout=3 * WALL_BOUND_S)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


@pytest.fixture(scope="module")
def good_corpus(tmp_path_factory) -> list[str]:
    root = tmp_path_factory.mktemp("good")
    write_tgz(str(root / "faces01.tgz"), {"faces/F1.obj": obj_bytes(TEMPLATE, FACES), "faces/F1/01.tar": frames_tar(),
                                          "faces/F1/02.tar": frames_tar(seed=4)})
    write_tgz(str(root / "rest.tgz"), {"audio/F1_01_cut.wav": audio_for(), "audio/F1_02_cut.wav": audio_for()})
    return [str(root / "faces01.tgz"), str(root / "rest.tgz")]


def report(case: str, run: dict) -> None:
    print(f"\n{case}: peak RSS {run['peak_rss'] / 2**20:.0f} MiB, {run['wall_s']:.1f} s")


def test_the_good_corpus_prepares_within_the_address_space_limit(good_corpus, tmp_path):
    run = prepare_limited(good_corpus, str(tmp_path / "out"))
    report("good corpus alone", run)
    assert run["rc"] == 0, run["out"]
    m = json.load(open(tmp_path / "out" / "manifest.json"))
    assert [s["key"] for s in m["samples"]] == ["F1_01", "F1_02"]


@pytest.mark.parametrize("case", list(CASES))
def test_hostile_input_is_reported_in_bounded_memory_and_time(case, good_corpus, tmp_path):
    build, (source, reason), also_written = CASES[case]
    (tmp_path / "case.tgz").write_bytes(build())
    run = prepare_limited([str(tmp_path / "case.tgz"), *good_corpus], str(tmp_path / "out"))
    report(case, run)
    assert run["rc"] == 0 and "Traceback" not in run["out"], run["out"]
    m = json.load(open(tmp_path / "out" / "manifest.json"))
    assert {s["key"] for s in m["samples"]} == {"F1_01", "F1_02", *also_written}
    records = [r for r in m["skipped"] + m["rejected"] if r["source"] == source and r["reason"] == reason]
    assert len(records) == 1, (m["skipped"], m["rejected"])
    lines = [ln for ln in run["out"].splitlines() if source in ln and reason in ln]
    assert len(lines) == 1, run["out"]
    assert run["peak_rss"] < PEAK_RSS_BOUND and run["wall_s"] < WALL_BOUND_S


def test_a_compressed_sequence_tar_may_inflate_only_to_the_member_limit(monkeypatch):
    """Its frames are all held at once, so its inflated size is bounded like one member's
    (the limit is lowered here so that the test inflates 2 MiB, not 1 GiB)."""
    monkeypatch.setattr(archive, "MAX_MEMBER_BYTES", 1 << 20)
    blobs = {f"frame_{i + 1:03d}.vl": bytes(100_000) for i in range(20)}
    with pytest.raises(InputError) as e:
        [m.read() for m in iter_tar_bytes(tar_bytes(blobs, gz=True), "faces01.tgz:faces/F1/01.tar", [])]
    assert e.value.reason == "too_large" and e.value.source == "faces01.tgz:faces/F1/01.tar"


@pytest.mark.parametrize("compressed", [False, True])
def test_a_member_over_the_limit_is_streamed_past_and_the_rest_read(monkeypatch, compressed):
    """A tar whose first member really holds more than the (lowered) limit: that one is refused
    when read, the next is read whole."""
    monkeypatch.setattr(archive, "MAX_MEMBER_BYTES", 1 << 20)
    data = tar_bytes({"big.bin": bytes(3 << 20), "small.bin": b"after"}, gz=compressed)
    got = {}
    for m in archive.iter_tar_stream(gzip.GzipFile(fileobj=io.BytesIO(data)) if compressed else io.BytesIO(data),
                                     "x.tgz", []):
        try:
            got[m.name] = bytes(m.read())
        except InputError as exc:
            got[m.name] = (exc.reason, exc.source)
    assert got == {"big.bin": ("too_large", "x.tgz:big.bin"), "small.bin": b"after"}


def test_a_stream_member_grows_its_buffer_with_the_bytes_that_arrive():
    """A member claiming 900 MB (under the limit) in a stream that ends after 2 MB: the read fails
    as damaged having allocated about what arrived, not 900 MB."""
    info = tarfile.TarInfo("faces/F1/03.tar")
    info.size = 900 << 20
    stream = io.BytesIO(info.tobuf(tarfile.USTAR_FORMAT) + os.urandom(2 << 20))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(InputError) as e:
        for m in archive.iter_tar_stream(stream, "case.tgz", []):
            m.read()
    grown = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) * 1024
    assert e.value.reason == "unreadable" and e.value.source == MEMBER_03 and "early" in e.value.message
    assert grown < 64 << 20


# --- sequence tars in every tar format --------------------------------------------------------
LONG_DIR = "01/" + "d" * 120  # past ustar's 100-byte name field: a ustar prefix, GNU long names, PAX paths


def tarfile_sequence(frames: np.ndarray, fmt: int) -> bytes:
    """A sequence tar written by the standard library; PAX with a global header and per-member records."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=fmt,
                      pax_headers={"comment": "global"} if fmt == tarfile.PAX_FORMAT else None) as tf:
        for i, frame in enumerate(frames):
            data = vl_bytes(frame)
            info = tarfile.TarInfo(f"{LONG_DIR}/frame_{i + 1:03d}.vl")
            info.size = len(data)
            if fmt == tarfile.PAX_FORMAT:
                info.pax_headers = {"mtime": "1700000000.25", "comment": "per member"}
            tf.addfile(info, io.BytesIO(data))
    return buf.getvalue()


def tar_command_sequence(frames: np.ndarray, fmt: str, folder) -> bytes:
    """A sequence tar written by the ``tar`` command (``--format=posix`` or ``gnu``)."""
    (folder / LONG_DIR).mkdir(parents=True)
    for i, frame in enumerate(frames):
        (folder / LONG_DIR / f"frame_{i + 1:03d}.vl").write_bytes(vl_bytes(frame))
    return subprocess.run(["tar", f"--format={fmt}", "-cf", "-", "-C", str(folder), "01"], check=True,
                          capture_output=True).stdout


def sequence_tars(frames: np.ndarray, tmp_path) -> dict[str, bytes]:
    tars = {name: tarfile_sequence(frames, fmt) for name, fmt in
            (("ustar", tarfile.USTAR_FORMAT), ("gnu", tarfile.GNU_FORMAT), ("pax", tarfile.PAX_FORMAT))}
    if shutil.which("tar"):
        tars.update({f"tar --format={fmt}": tar_command_sequence(frames, fmt, tmp_path / f"files-{fmt}")
                     for fmt in ("posix", "gnu")})
    return tars


def test_pax_and_gnu_sequence_tars_prepare_like_ustar_ones(tmp_path):
    from fxh_data.dataset.reader import PreparedDataset
    from fxh_data.prepare.pipeline import PrepareOptions, prepare

    frames = frames_around(TEMPLATE, T)
    tars = sequence_tars(frames, tmp_path)
    assert b"././@LongLink" in tars["gnu"] and b"path=" in tars["pax"] and b"comment=global" in tars["pax"]
    vertices = {}
    for name, seq in tars.items():
        root = tmp_path / ("corpus " + name).replace(" ", "_")
        root.mkdir()
        write_tgz(str(root / "faces01.tgz"), {"faces/F1.obj": obj_bytes(TEMPLATE, FACES), "faces/F1/01.tar": seq})
        write_tgz(str(root / "rest.tgz"), {"audio/F1_01_cut.wav": audio_for()})
        prepare([str(root / "faces01.tgz"), str(root / "rest.tgz")], str(root / "out"), PrepareOptions(progress=False))
        vertices[name] = PreparedDataset(str(root / "out"))["F1_01"].vertices
    assert len(vertices["ustar"]) == T
    for name, v in vertices.items():
        np.testing.assert_array_equal(v, vertices["ustar"], err_msg=name)


# --- malformed PAX headers and sample rates, in process ---------------------------------------
@pytest.fixture
def alarm():
    """Interrupts a test still running after 10 s: a parser that loops fails instead of hanging."""
    def interrupt(signum, frame):
        raise TimeoutError("still running after 10 s")

    previous = signal.signal(signal.SIGALRM, interrupt)
    signal.alarm(10)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, previous)


@pytest.mark.parametrize("records", [b"0 path=x\n", b"99 path=x\n", b"x path=x\n", b"-9 path=x\n", b"9 pathx\n",
                                     b"11 path=abc", b"15 size=12ab\n", b"12 size=-1\n", b"12 size=\xff\n",
                                     b"junk 3 x"])
def test_every_malformed_pax_header_is_one_input_error(records, alarm):
    data = pax_header(records) + frames_tar()
    with pytest.raises(InputError) as e:
        for m in iter_tar_bytes(data, "faces01.tgz:faces/F1/01.tar", []):
            m.read()
    assert e.value.reason == "unreadable" and e.value.source == "faces01.tgz:faces/F1/01.tar"
    assert "PAX" in e.value.message, e.value.message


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
