"""The tar reader (fxh_data/io/archive.py) on hostile input: members over the size limit streamed
past, compressed sequence tars bounded, PAX and GNU headers read like ustar ones, every malformed PAX
header one InputError, and property tests of tar framing in memory, compressed and streamed."""

import gzip
import io
import os
import resource
import shutil
import signal
import subprocess
import tarfile

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st
from kit import (
    FACES,
    FRAME,
    FUZZ,
    MEMBER_03,
    OPTS,
    TEMPLATE,
    T,
    audio_for,
    file_hashes,
    frames_around,
    frames_tar,
    mutated,
    noise_audio,
    obj_bytes,
    outcome,
    pax_header,
    small_face,
    tar_bytes,
    vl_bytes,
    wav_bytes,
    write_tgz,
)

from fxh_data.errors import InputError
from fxh_data.io import archive
from fxh_data.io.archive import iter_tar_bytes, iter_tar_stream
from fxh_data.prepare.pipeline import PrepareOptions, prepare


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


# --- malformed PAX headers, in process ------------------------------------------------------------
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


# --- tar framing ------------------------------------------------------------------------------
MEMBERS = {"frame_001.vl": vl_bytes(FRAME), "01/" + "d" * 120 + "/frame_002.vl": b"x" * 700, "notes.txt": b""}


FORMATS = {"ustar": tarfile.USTAR_FORMAT, "gnu": tarfile.GNU_FORMAT, "pax": tarfile.PAX_FORMAT}


def member_blocks(fmt: int, sizes: dict[str, int] | None = None, pax: dict[str, bytes] | None = None) -> list[bytes]:
    """The tar of MEMBERS as header+data pieces, one per member; ``sizes`` makes a header claim
    another size than its data, ``pax`` puts a raw PAX header (any records) before a member."""
    pieces = []
    for name, data in MEMBERS.items():
        info = tarfile.TarInfo(name)
        info.size = (sizes or {}).get(name, len(data))
        head = b""
        if name in (pax or {}):
            ext = tarfile.TarInfo("././@PaxHeader")
            ext.type, ext.size = tarfile.XHDTYPE, len(pax[name])
            head = ext.tobuf(tarfile.USTAR_FORMAT) + pax[name] + bytes(-len(pax[name]) % 512)
        fmt_for_size = tarfile.GNU_FORMAT if fmt == tarfile.USTAR_FORMAT and info.size >= 8**11 else fmt
        pieces.append(head + info.tobuf(fmt_for_size, "utf-8", "surrogateescape") + data + bytes(-len(data) % 512))
    return pieces


pax_record = st.one_of(
    st.builds(lambda n, k, v: b"%d %s=%s\n" % (n, k, v), st.integers(-5, 80), st.sampled_from([b"path", b"size", b"x"]),
              st.sampled_from([b"", b"frame_009.vl", b"12", b"-1", b"1e9", b"99999999999999999999", b"\xff\x00"])),
    st.binary(max_size=24))


@st.composite
def hostile_tar(draw) -> bytes:
    """A tar of MEMBERS in some format, with headers claiming other sizes, raw PAX headers
    inserted, then mutated bytes; sometimes gzip-compressed."""
    fmt = FORMATS[draw(st.sampled_from(sorted(FORMATS)))]
    names = list(MEMBERS)
    sizes = draw(st.dictionaries(st.sampled_from(names), st.one_of(st.integers(0, 4096), st.integers(0, 2**40))))
    pax = draw(st.dictionaries(st.sampled_from(names), st.lists(pax_record, max_size=3).map(b"".join)))
    data = draw(mutated(b"".join(member_blocks(fmt, sizes, pax)) + bytes(1024)))
    return gzip.compress(data) if draw(st.booleans()) else data


def read_all(data: bytes, via: str) -> list[tuple[str, bytes]]:
    """Every member's (name, data) the way the stager reads a sequence tar: the first
    InputError ends it."""
    if via == "stream":
        stream = gzip.GzipFile(fileobj=io.BytesIO(data)) if data[:2] == b"\x1f\x8b" else io.BytesIO(data)
        members = iter_tar_stream(stream, "t.tar", [])
    else:
        members = iter_tar_bytes(data, "t.tar", [])
    return [(m.name, bytes(m.read())) for m in members]


@FUZZ
@given(st.one_of(st.binary(max_size=1600), hostile_tar()), st.sampled_from(["memory", "stream"]))
@example(b"".join(member_blocks(tarfile.PAX_FORMAT, pax={"frame_001.vl": b"0 path=x\n"})) + bytes(1024), "memory")
@example(b"".join(member_blocks(tarfile.GNU_FORMAT, sizes={"frame_001.vl": 10**11})) + bytes(1024), "stream")
@example(gzip.compress(b"".join(member_blocks(tarfile.USTAR_FORMAT, sizes={"notes.txt": 900 << 20}))), "memory")
def test_tar_framing(data, via):
    got = outcome(read_all, data, via)
    assert isinstance(got, (list, InputError))


@pytest.mark.parametrize("fmt", sorted(FORMATS))
@pytest.mark.parametrize("compressed", [False, True])
@pytest.mark.parametrize("via", ["memory", "stream"])
def test_valid_tars_read_exactly(fmt, compressed, via):
    data = b"".join(member_blocks(FORMATS[fmt])) + bytes(1024)
    got = outcome(read_all, gzip.compress(data) if compressed else data, via)
    assert got == list(MEMBERS.items())


def _tgz_of(tmp, name, members):
    path = os.path.join(tmp, name)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    write_tgz(path, members)
    return path


def _hand_corpus(seed_a, seed_b):
    """Members of a one-subject corpus whose sequence 01 differs by seed: (template, sequence, audio)."""
    template, faces = small_face()
    audio = wav_bytes(noise_audio(10 / 25 + 0.01, 16000), 16000)
    seq = {s: tar_bytes({f"frame_{i + 1:03d}.vl": vl_bytes(f) for i, f in enumerate(frames_around(template, 10, s))})
           for s in (seed_a, seed_b)}
    return obj_bytes(template, faces), seq, audio


def test_archives_with_the_same_name_in_two_folders_resolve_by_full_path(tmp_path):
    obj, seq, audio = _hand_corpus(1, 2)
    a = _tgz_of(tmp_path, "a/faces01.tgz", {"faces/F1.obj": obj, "faces/F1/01.tar": seq[1]})
    b = _tgz_of(tmp_path, "b/faces01.tgz", {"faces/F1/01.tar": seq[2]})
    rest = _tgz_of(tmp_path, "rest.tgz", {"audio/F1_01_cut.wav": audio})
    outs = []
    for i, order in enumerate(([a, b, rest], [rest, b, a])):
        out = str(tmp_path / f"ds{i}")
        m = prepare(order, out, PrepareOptions(**OPTS)).manifest
        outs.append(out)
        assert m.provenance.sequences["F1_01"]["scan"] == "a/faces01.tgz:faces/F1/01.tar"
        assert (m.rejected[0].source, m.rejected[0].reason) == ("b/faces01.tgz:faces/F1/01.tar", "duplicate")
        assert sorted(i.path for i in m.provenance.inputs) == ["a/faces01.tgz", "b/faces01.tgz", "rest.tgz"]
    assert file_hashes(outs[0]) == file_hashes(outs[1])


def test_the_same_member_twice_in_an_archive_keeps_the_first_on_every_run(tmp_path):
    import io
    import tarfile

    obj, seq, audio = _hand_corpus(1, 2)
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tf:
        for name, data in (("faces/F1.obj", obj), ("faces/F1/01.tar", seq[1]), ("faces/F1/01.tar", seq[2]),
                           ("audio/F1_01_cut.wav", audio)):
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tf.addfile(info, io.BytesIO(data))
    path = tmp_path / "faces01.tgz"
    path.write_bytes(buf.getvalue())
    for run in range(2):
        out = str(tmp_path / f"ds{run}")
        m = prepare([str(path)], out, PrepareOptions(**OPTS)).manifest
        assert m.counts.written == 1
        dup = [r for r in m.rejected if r.reason == "duplicate"]
        assert len(dup) == 1 and dup[0].source == "faces01.tgz:faces/F1/01.tar" and "first copy" in dup[0].message
    assert file_hashes(str(tmp_path / "ds0")) == file_hashes(str(tmp_path / "ds1"))
    from fxh_data.dataset.reader import PreparedDataset

    got = PreparedDataset(str(tmp_path / "ds0"))["F1_01"].vertices
    expected = PreparedDataset(str(tmp_path / "ds0")).to_raw("F1", got)
    template, _ = small_face()
    np.testing.assert_allclose(expected, frames_around(template, 10, 1), atol=1e-3)  # the first copy's frames
