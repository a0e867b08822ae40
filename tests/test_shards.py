"""The shard format (fxh_data/dataset/shards.py): what ``ShardWriter`` writes, it hands back as
records that locate every member in the file; ``TarCheck`` follows the same layout as it streams."""

import hashlib
import tarfile

import numpy as np
import pytest

from fxh_data.dataset.records import Member
from fxh_data.dataset.shards import BLOCK, ShardWriter, TarCheck, TarMember, read_tar_index
from fxh_data.errors import DatasetError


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
