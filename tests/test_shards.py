"""The shard format (fxh_data/dataset/shards.py): what ``ShardWriter`` writes, it hands back as
records that locate every member in the file; ``TarCheck`` follows the same layout as it streams."""

import hashlib
import tarfile

import numpy as np
import pytest
from kit import (
    OPTS,
    frames_around,
    noise_audio,
    obj_bytes,
    small_face,
    tar_bytes,
    vl_bytes,
    wav_bytes,
    write_tgz,
)

from fxh_data.dataset.records import Member
from fxh_data.dataset.shards import BLOCK, ShardWriter, TarCheck, TarMember, read_tar_index
from fxh_data.errors import DatasetError
from fxh_data.prepare.pipeline import PrepareOptions, prepare


def _shard(path) -> tuple[bytes, dict[str, Member], np.ndarray]:
    frames = np.arange(2 * 5 * 3, dtype=np.float32).reshape(2, 5, 3)
    writer = ShardWriter(str(path))
    members = {"F1_01.vertices.npy": writer.add_array("F1_01.vertices.npy", np.float32, frames.shape,
                                                      [frames[:1], frames[1:]]),
               "F1_01.json": writer.add("F1_01.json", 7, [b'{"a":', b"1}"])}
    writer.close()
    return path.read_bytes(), members, frames


def test_the_writer_hands_back_records_that_locate_each_member(tmp_path):
    data, members, frames = _shard(tmp_path / "shard-000000.tar")
    vertices, meta = members["F1_01.vertices.npy"], members["F1_01.json"]
    assert isinstance(vertices, Member) and isinstance(meta, Member)
    assert (vertices.dtype, vertices.shape, vertices.data_offset % 64) == ("<f4", (2, 5, 3), 0)
    assert (meta.size, meta.sha256, meta.data_offset) == (7, hashlib.sha256(b'{"a":1}').hexdigest(), None)
    assert np.array_equal(np.frombuffer(data, "<f4", frames.size, vertices.data_offset).reshape(2, 5, 3), frames)
    assert [(n, m.offset, m.size) for n, m in members.items()] == read_tar_index(str(tmp_path / "shard-000000.tar"))
    with tarfile.open(tmp_path / "shard-000000.tar") as tf:
        assert tf.extractfile("F1_01.json").read() == b'{"a":1}'
    assert Member.from_json(vertices.to_json()) == vertices  # the record the manifest holds, round-tripped


@pytest.mark.parametrize("chunk", [1, 7, BLOCK, 10**6])
def test_tar_check_follows_what_the_writer_wrote(tmp_path, chunk):
    data, members, _ = _shard(tmp_path / "shard-000000.tar")
    expected = {n: TarMember(n, m.offset, m.size, m.sha256) for n, m in members.items()}
    check = TarCheck("s.tar", expected)
    for i in range(0, len(data), chunk):
        check.feed(data[i:i + chunk])
    check.finish()
    damaged = bytearray(data)
    damaged[members["F1_01.json"].offset] ^= 1
    check = TarCheck("s.tar", expected)
    with pytest.raises(DatasetError, match=r"^s\.tar: member F1_01\.json: sha256 differs from the manifest"):
        check.feed(bytes(damaged))


def test_claims_in_npy_headers_frame_names_and_file_sizes_allocate_nothing(tmp_path, monkeypatch):
    import fxh_data.io.archive as archive

    ff = tmp_path / "ff"
    (ff / "vertices_npy").mkdir(parents=True)
    (ff / "wav").mkdir()
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f4", "fortran_order": False, "shape": (10**9, 30, 3)})
    (ff / "vertices_npy" / "F1_01.npy").write_bytes(buf.getvalue() + bytes(360))  # claims 360 GB
    (ff / "wav" / "F1_01.wav").write_bytes(wav_bytes(noise_audio(0.5, 16000), 16000))
    m = prepare([str(ff)], str(tmp_path / "ds"), PrepareOptions(corpus="faceformer", **OPTS)).manifest
    assert (m.skipped[0].reason == "unreadable"
            and "header claims (1000000000, 30, 3)" in m.skipped[0].message)

    template, faces = small_face()
    frames = {f"frame_{i + 1:03d}.vl": vl_bytes(f) for i, f in enumerate(frames_around(template, 10))}
    frames["frame_" + "9" * 5000 + ".vl"] = b"x"  # int() of 5000 digits raises; it is no frame number
    corpus = tmp_path / "c"
    corpus.mkdir()
    write_tgz(str(corpus / "faces01.tgz"), {
        "faces/F1.obj": obj_bytes(template, faces), "faces/F1/01.tar": tar_bytes(frames),
        "audio/F1_01_cut.wav": wav_bytes(noise_audio(10 / 25 + 0.01, 16000), 16000)})
    m = prepare([str(corpus)], str(tmp_path / "ds2"), PrepareOptions(**OPTS)).manifest
    assert m.counts.written == 1
    assert any("not numbered" in r.message for r in m.rejected)

    loose = tmp_path / "loose"
    (loose / "audio").mkdir(parents=True)
    (loose / "audio" / "F1_01_cut.wav").write_bytes(wav_bytes(noise_audio(1.0, 16000), 16000))
    monkeypatch.setattr(archive, "MAX_MEMBER_BYTES", 1000)  # files read whole obey the member limit
    m = prepare([str(loose)], str(tmp_path / "ds3"), PrepareOptions(**OPTS, jobs=1)).manifest
    assert m.skipped[0].reason == "missing_scan"
    assert [(r.source, r.reason) for r in m.rejected] == [("loose/audio/F1_01_cut.wav", "too_large")]
