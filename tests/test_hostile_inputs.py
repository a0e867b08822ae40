"""Hostile inputs: headers that lie about sizes, counts and rates, gzip bombs, malformed PAX
records. Each is prepared beside a good corpus by ``fxh-data prepare`` in a child process
limited to 1 GiB of address space: the child must finish in time with exit status 0, the good
sequences written, the hostile input named in one line with its reason. Every input is built
here; the peak memory and wall time of each case are printed (``pytest -s``)."""

import gzip
import json
import os
import struct
import subprocess
import sys
import tarfile

import numpy as np
import pytest
from kit import (
    FACES,
    MEMBER_03,
    TEMPLATE,
    audio_for,
    frames_tar,
    obj_bytes,
    pax_header,
    tar_bytes,
    wav_claiming_rate,
    write_tgz,
)

ADDRESS_SPACE = 1 << 30  # bytes: the child's whole virtual memory (RLIMIT_AS)
PEAK_RSS_BOUND = 256 << 20  # bytes of resident memory any case may reach (the good corpus alone: ~50 MB)
WALL_BOUND_S = 60  # seconds a case may take (the slowest, the gzip bomb, inflates 6 GiB in ~2 s)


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


GOOD_F1_04 = {"faces/F1/04.tar": frames_tar(seed=5), "audio/F1_04_cut.wav": audio_for()}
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
