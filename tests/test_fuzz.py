"""Property tests for the byte-level readers: the .vl codec, tar framing (in memory, compressed
and streamed), OBJ, legacy VTK and audio. On any input a reader gives either a correct result
(for unmodified valid input: exactly the values written) or exactly one InputError: never
another exception, a hang, or memory beyond a small bound. Examples are derandomised and
budgeted so that the file runs in a few seconds."""

import gzip
import io
import signal
import struct
import tarfile
import tracemalloc
from contextlib import contextmanager

import numpy as np
import pytest
import soxr
import trimesh  # noqa: F401  (imported here, so that no example counts its import)
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st
from hypothesis.control import currently_in_test_context
from kit import mutated, noise_audio, obj_bytes, small_face, vl_bytes, wav_bytes

from fxh_data.errors import InputError
from fxh_data.io.archive import iter_tar_bytes, iter_tar_stream
from fxh_data.io.audio import decode_audio
from fxh_data.io.mesh import read_mesh
from fxh_data.io.vl import decode_vl

GUARD_S = 2.0  # seconds one example may run: a reader that loops is interrupted, and fails
MEMORY_BOUND = 32 << 20  # bytes one example may allocate at its peak (inputs are a few KB)
FUZZ = settings(max_examples=400, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


class Hang(Exception):
    """A reader ran past GUARD_S."""


@contextmanager
def bounded():
    """Fail the body when it runs past GUARD_S (an alarm interrupts a Python loop) or allocates
    more than MEMORY_BOUND at its peak (tracemalloc sees Python's and numpy's allocations)."""
    def alarm(signum, frame):
        raise Hang(f"still running after {GUARD_S} s")

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, GUARD_S)
    tracemalloc.start()
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    assert peak < MEMORY_BOUND, f"{peak} bytes allocated"


def outcome(read, *args):
    """``read(*args)``, or the InputError it raised; any other exception fails the test."""
    with bounded():
        try:
            got = read(*args)
        except InputError as exc:
            assert str(exc).startswith(f"{exc.source}: ") and exc.reason, exc
            tally(f"InputError {exc.reason}")
            return exc
    tally("read")
    return got


def tally(what: str) -> None:
    """Count an outcome under a property test (``--hypothesis-show-statistics`` shows their spread)."""
    if currently_in_test_context():
        event(what)


# --- .vl --------------------------------------------------------------------------------------
FRAME = np.random.default_rng(0).normal(0, 100, (7, 3)).astype(np.float32)


@FUZZ
@given(st.one_of(st.binary(max_size=120), mutated(vl_bytes(FRAME))))
@example(vl_bytes(FRAME))
@example(struct.pack("<I", 2**32 - 1) + bytes(12))
def test_decode_vl(data):
    got = outcome(decode_vl, data, "f.vl")
    if isinstance(got, InputError):
        return
    assert got.dtype == np.float32 and got.shape == ((len(data) - 4) // 12, 3)
    if data == vl_bytes(FRAME):
        np.testing.assert_array_equal(got, FRAME)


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


# --- OBJ and VTK ------------------------------------------------------------------------------
number = st.one_of(st.floats(-1e6, 1e6, width=32).map(repr), st.integers(-1000, 1000).map(str),
                   st.floats(width=32).map(repr), st.integers(-10**25, 10**25).map(str),
                   st.sampled_from(["x", "1e999", "-", "nan", "0x10", ""]))
obj_index = st.builds(lambda i, tail: f"{i}{tail}", st.integers(-3, 6) | st.integers(-10**25, 10**25),
                      st.sampled_from(["", "/1", "//1", "/1/1", "/", "/x"]))
obj_line = st.one_of(st.lists(number, min_size=3, max_size=4).map(lambda xs: " ".join(["v", *xs])),
                     st.lists(number, max_size=5).map(lambda xs: " ".join(["v", *xs])),
                     st.lists(obj_index, max_size=5).map(lambda xs: " ".join(["f", *xs])),
                     st.sampled_from(["vt 0.5 0.5", "vn 0 0 1", "# comment", "", "o face", "v", "f"]))
FACE_V, FACE_F = small_face(n=6)


def check_mesh(got) -> None:
    if isinstance(got, InputError):
        return
    verts, faces = got
    assert verts.dtype == np.float64 and verts.ndim == 2 and verts.shape[1] == 3 and np.isfinite(verts).all()
    assert faces is None or (faces.dtype == np.int64 and faces.shape[1:] == (3,) and
                             (faces.size == 0 or 0 <= faces.min() <= faces.max() < len(verts)))


@FUZZ
@given(st.one_of(st.lists(obj_line, max_size=12).map(lambda ls: "\n".join(ls).encode()),
                 mutated(obj_bytes(FACE_V, FACE_F)), st.binary(max_size=200)))
@example(b"v 1 2 3\nv 1 2 3\nv 1 2 3\nf 1 2 99999999999999999999999\n")
def test_read_obj(data):
    check_mesh(outcome(read_mesh, data, "t.obj"))


def test_valid_obj_reads_exactly():
    verts, faces = outcome(read_mesh, obj_bytes(FACE_V, FACE_F), "t.obj")
    np.testing.assert_array_equal(verts, FACE_V)
    np.testing.assert_array_equal(faces, FACE_F)


def vtk_bytes(verts: np.ndarray, faces: np.ndarray, binary: bool) -> bytes:
    """Legacy VTK 3.0 POLYDATA, ASCII or big-endian binary, written here."""
    head = (f"# vtk DataFile Version 3.0\nt\n{'BINARY' if binary else 'ASCII'}\nDATASET POLYDATA\n"
            f"POINTS {len(verts)} double\n")
    cells = np.column_stack([np.full(len(faces), 3), faces])
    polys = f"\nPOLYGONS {len(faces)} {cells.size}\n"
    if binary:
        return head.encode() + verts.astype(">f8").tobytes() + polys.encode() + cells.astype(">i4").tobytes() + b"\n"
    return (head + "\n".join(" ".join(repr(x) for x in row) for row in verts.tolist()) + polys
            + "\n".join(" ".join(map(str, row)) for row in cells.tolist()) + "\n").encode()


vtk_count = st.one_of(st.integers(-3, 12), st.integers(-2**63, 2**63).map(str), st.sampled_from(["x", "1.5"])).map(str)


@st.composite
def vtk_text(draw) -> bytes:
    """A legacy VTK header, then sections with any counts and types and any values."""
    version = draw(st.sampled_from(["2.0", "3.0", "5.1"]))
    mode = draw(st.sampled_from(["ASCII", "BINARY", "XML"]))
    lines = [f"# vtk DataFile Version {version}", "t", mode, draw(st.sampled_from(["DATASET POLYDATA", "DATASET X"]))]
    for _ in range(draw(st.integers(0, 4))):
        key = draw(st.sampled_from(["POINTS", "POLYGONS", "VERTICES", "LINES", "OFFSETS", "CONNECTIVITY",
                                    "POINT_DATA", "FIELD"]))
        words = draw(st.lists(vtk_count, max_size=2)) + [draw(st.sampled_from(["float", "double", "int",
                                                                                "vtktypeint64", "char", ""]))]
        lines += [" ".join([key, *words]), " ".join(draw(st.lists(number, max_size=12)))]
    tail = draw(st.binary(max_size=48)) if mode == "BINARY" else b""
    return "\n".join(lines).encode() + b"\n" + tail


@FUZZ
@given(st.one_of(vtk_text(), mutated(vtk_bytes(FACE_V, FACE_F, False)), mutated(vtk_bytes(FACE_V, FACE_F, True))))
@example(b"# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 3 float\n1 2 3 4 5 6 7 8 9\n"
         b"POLYGONS 1 4\n-1 0 1 2\n")
def test_read_vtk(data):
    check_mesh(outcome(read_mesh, data, "t.vtk"))


@pytest.mark.parametrize("section", ["POINTS -1 float\n1 2 3\n", "POINTS 3 float\n1 2 3 4 5 6 7 8 9\nPOLYGONS 1 -4\n"])
def test_a_negative_vtk_count_is_malformed_not_empty(section):
    got = outcome(read_mesh, b"# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\n" + section.encode(), "t.vtk")
    assert isinstance(got, InputError) and "negative" in got.message


@pytest.mark.parametrize("binary", [False, True])
@pytest.mark.parametrize("suffix", ["vtk", "ply"])
def test_valid_vtk_and_ply_read_exactly(suffix, binary):
    data = (vtk_bytes if suffix == "vtk" else ply_bytes)(FACE_V, FACE_F, binary)
    verts, faces = outcome(read_mesh, data, f"t.{suffix}")
    np.testing.assert_array_equal(verts, FACE_V)
    np.testing.assert_array_equal(faces, FACE_F)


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


# --- PLY (read by trimesh, its header checked first) -------------------------------------------
def ply_bytes(verts: np.ndarray, faces: np.ndarray, binary: bool) -> bytes:
    """A PLY written here: ASCII, or binary little-endian (float64 x y z, uchar-int face lists)."""
    head = (f"ply\nformat {'binary_little_endian' if binary else 'ascii'} 1.0\nelement vertex {len(verts)}\n"
            "property double x\nproperty double y\nproperty double z\n"
            f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n").encode()
    if binary:
        rows = b"".join(b"\x03" + struct.pack("<3i", *f) for f in faces.tolist())
        return head + verts.astype("<f8").tobytes() + rows
    return head + "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in verts.tolist()).encode() + \
        "".join(f"3 {a} {b} {c}\n" for a, b, c in faces.tolist()).encode()


@pytest.mark.parametrize("binary", [False, True])
@pytest.mark.parametrize("element, count", [("vertex", len(FACE_V)), ("face", len(FACE_F))])
def test_a_ply_header_claiming_more_rows_than_bytes_is_refused_before_trimesh(binary, element, count):
    data = ply_bytes(FACE_V, FACE_F, binary).replace(f"element {element} {count}\n".encode(),
                                                     f"element {element} 4000000000\n".encode())
    got = outcome(read_mesh, data, "t.ply")
    assert isinstance(got, InputError) and "4000000" in got.message


def test_a_truncated_ascii_ply_is_an_error_not_fewer_vertices():
    data = ply_bytes(FACE_V, np.zeros((0, 3), int), False)
    got = outcome(read_mesh, data[:data.rindex(b"\n", 0, -1) + 1], "t.ply")
    assert isinstance(got, InputError) and "declares 6 vertices" in got.message



@settings(FUZZ, max_examples=100)
@given(st.one_of(mutated(ply_bytes(FACE_V, FACE_F, False)), mutated(ply_bytes(FACE_V, FACE_F, True))))
def test_read_ply(data):
    check_mesh(outcome(read_mesh, data, "t.ply"))


QUAD_PLY = (b"ply\nformat binary_big_endian 1.0\nelement vertex 4\nproperty uchar red\nproperty float x\n"
            b"property double y\nproperty float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n"
            + np.zeros(4, [("red", "u1"), ("x", ">f4"), ("y", ">f8"), ("z", ">f4")]).tobytes()
            + b"\x04" + np.arange(4, dtype=">i4").tobytes() + b"\x03" + np.arange(3, dtype=">i4").tobytes())
ply_type = st.sampled_from(["char", "uchar", "short", "int", "uint", "float", "double", "float64", "int128", ""])


@st.composite
def ply_text(draw) -> bytes:
    """A PLY header of any elements (any counts, huge ones too), properties and lists of any
    types, then ASCII numbers or binary bytes."""
    fmt = draw(st.sampled_from(["ascii", "binary_little_endian", "binary_big_endian", "xml"]))
    lines = ["ply", f"format {fmt} 1.0"]
    for _ in range(draw(st.integers(0, 3))):
        count = draw(st.integers(0, 6) | st.integers(0, 10**12) | st.just(-1))
        lines.append(f"element {draw(st.sampled_from(['vertex', 'face', 'edge']))} {count}")
        for _ in range(draw(st.integers(0, 4))):
            name = draw(st.sampled_from(["x", "y", "z", "vertex_indices", "nx", "x"]))
            if draw(st.booleans()):
                lines.append(f"property list {draw(ply_type)} {draw(ply_type)} {name}")
            else:
                lines.append(f"property {draw(ply_type)} {name}")
    body = (" ".join(draw(st.lists(number, max_size=24))) + "\n").encode() if fmt == "ascii" else \
        draw(st.binary(max_size=96))
    return ("\n".join(lines) + "\nend_header\n").encode() + body


@settings(FUZZ, max_examples=200)
@given(st.one_of(ply_text(), mutated(QUAD_PLY), mutated(ply_bytes(FACE_V, FACE_F, False))), st.booleans())
def test_read_ply_any_header_and_frames(data, faces):
    check_mesh(outcome(read_mesh, data, "t.ply", faces))


@settings(FUZZ, max_examples=200)
@given(st.one_of(st.lists(obj_line, max_size=12).map(lambda ls: "\r\n".join(ls).encode()),
                 mutated(obj_bytes(FACE_V, FACE_F))))
def test_read_obj_frames(data):
    check_mesh(outcome(read_mesh, data, "t.obj", False))


def test_the_quad_ply_reads_exactly():
    verts, faces = outcome(read_mesh, QUAD_PLY, "t.ply")
    assert verts.tolist() == [[0, 0, 0]] * 4 and faces.tolist() == [[0, 1, 2], [0, 2, 3], [0, 1, 2]]
