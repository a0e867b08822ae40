"""The shards and templates.npz of every built-in corpus stay byte-identical across refactors.

The reference digests below were computed by the code before the corpus contract (issue 10)
moved BIWI, VOCASET, the trainers' layout and mesh sequences onto it. A change to any of them
is a change to the dataset format of existing corpora: it must be deliberate, come with a new
schema version, and update these digests in the same commit.
"""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest
from conftest import corpus_archives
from kit import file_hashes, frames_around, noise_audio, ply_ascii, small_face, wav_bytes, write_vocaset

from fxh_data.prepare.pipeline import PrepareOptions, prepare

OPTS = dict(progress=False, shard_bytes=3_000_000)


def _faceformer_layout(root: str) -> None:
    """The trainers' layout by hand: wav/, vertices_npy/ (T, 3V), templates.pkl, a topology .ply."""
    template, faces = small_face(seed=3, n=24)
    os.makedirs(os.path.join(root, "wav"))
    os.makedirs(os.path.join(root, "vertices_npy"))
    os.makedirs(os.path.join(root, "templates"))
    for i, name in enumerate(["F2_01", "F2_41", "M9_e03"]):
        frames = frames_around(template, 11 + i, seed=i)
        np.save(os.path.join(root, "vertices_npy", f"{name}.npy"), frames.reshape(len(frames), -1))
        with open(os.path.join(root, "wav", f"{name}.wav"), "wb") as f:
            f.write(wav_bytes(noise_audio((11 + i) / 25, 16000, seed=i), 16000))
    with open(os.path.join(root, "templates.pkl"), "wb") as f:
        pickle.dump({"F2": template, "M9": template + 1.0}, f, protocol=2)
    with open(os.path.join(root, "templates", "topology.ply"), "wb") as f:
        f.write(ply_ascii(template, faces))


def _meshseq_layout(root: str) -> None:
    """Folders of per-frame PLY meshes, a template and FLAC audio."""
    import soundfile as sf

    template, faces = small_face(n=20)
    os.makedirs(os.path.join(root, "templates"))
    os.makedirs(os.path.join(root, "audio"))
    with open(os.path.join(root, "templates", "S1.ply"), "wb") as f:
        f.write(ply_ascii(template, faces))
    for i, seq in enumerate(["01", "e02"]):
        d = os.path.join(root, "S1", seq)
        os.makedirs(d)
        for t, frame in enumerate(frames_around(template, 8, seed=i)):
            with open(os.path.join(d, f"mesh{t + 1}.ply"), "wb") as f:
                f.write(ply_ascii(frame, faces))
        sf.write(os.path.join(root, "audio", f"S1_{seq}.flac"), noise_audio(8 / 25, 22050, seed=i), 22050)


def _prepared(kind: str, tmp_path, tiny_corpus) -> dict[str, str]:
    out = str(tmp_path / "ds")
    if kind in ("biwi", "biwi-codetalker-float16"):
        extra = dict(recipe="codetalker", vertex_dtype="float16") if kind != "biwi" else {}
        prepare(corpus_archives(tiny_corpus), out, PrepareOptions(**OPTS, **extra))
    elif kind == "vocaset":
        voca = str(tmp_path / "voca")
        write_vocaset(voca, {("FaceTalk_170728_03272_TA", "sentence01"): (24, 0.41),
                             ("FaceTalk_170728_03272_TA", "sentence02"): (20, 0.34),
                             ("FaceTalk_170809_00138_TA", "sentence21"): (22, 0.37)})
        prepare([voca], out, PrepareOptions(corpus="vocaset", **OPTS))
    elif kind == "faceformer":
        _faceformer_layout(str(tmp_path / "ff"))
        prepare([str(tmp_path / "ff")], out, PrepareOptions(corpus="faceformer", **OPTS))
    else:
        _meshseq_layout(str(tmp_path / "mesh"))
        prepare([str(tmp_path / "mesh")], out, PrepareOptions(corpus="meshseq", **OPTS))
    return file_hashes(out)


REFERENCE: dict[str, dict[str, str]] = {
    "biwi": {
        "shard-000000.tar": "b10202092d453c9016a446d6f4945aa5535531e59a8162d98911734ce0763366",
        "shard-000001.tar": "fc974f8e742881eb14a8bc2488df6646b9bc20f8acb2e5701ad3a5e790e8f30d",
        "shard-000002.tar": "535038f0271e66957dde42f16a40bdb446b27bb2ef6156f05034753055a68207",
        "shard-000003.tar": "2b7f992b6258c40bf92c8d2ddbe16b3763d5b8f980b9a83c3b35c44c67bd373a",
        "shard-000004.tar": "82cbece5616cf7de752ab4f9167040639bf6be56bbf9a70a58ce415f9abd05e3",
        "shard-000005.tar": "9c9565df5afab4bd0fe5499e32130a47ccdc8d7b4896e639359492e03620d451",
        "shard-000006.tar": "c057ebe88643c3160fdd8eb921abb5d3422263f3bbe8e8f7785446ebcbb4188b",
        "shard-000007.tar": "87a74f80ef6d7d527fd3a0b39d5e1a850afb0b7cc1e5ef9ddaa7e0c24652de6a",
        "shard-000008.tar": "141c2dde1db7f8b5ca60624013fc92aded111286116381585a7acd276815a70c",
        "shard-000009.tar": "a17d2aef621d435982e85a825fd56ffb87f08207c7ad25352b9c43074f6843fb",
        "shard-000010.tar": "1b26332b43cfb45e55b620a767c06d895a10a96264997a7048e8db279e67ac05",
        "shard-000011.tar": "368abe5591c998f2eb4b186f5df96702f574dbd21204c6c4316d847c93c79aa3",
        "shard-000012.tar": "594b755c6d1266ca3a7964fa73738d37450cbb4f74ebac101d6ee10fd06fa91a",
        "shard-000013.tar": "fd6a968d948d254179fe44f2d730b3fab5ed6a17e7e7e621018118fcd83dcc40",
        "shard-000014.tar": "a00db45dad172513de7a06df94d796cae585f07953233fa966cb11f6ee8dffce",
        "shard-000015.tar": "ecccc0535bc46ead09451bcb6d15e481b0423fc778b1458a9cb106ebb6239bda",
        "shard-000016.tar": "24247dbe5a5bf21cfb94d8665c52485220fa38174fdd8f2ba37d816dacd2b996",
        "shard-000017.tar": "122e02d87a4544ffbf7caf246063db3e5120761cdc9a37ab6e88825456d895d5",
        "shard-000018.tar": "2d673fe61ad618c12c6e19ab0b395e6d6bdd9f871f9538c3d12888fa9a334267",
        "templates.npz": "021bd3e24ff879f5f2c9729642f8eb12557f66e3dfaf2f321f5f9922814e504a",
    },
    "biwi-codetalker-float16": {
        "shard-000000.tar": "aa8676f67c545c71a18db2a1c51f3471af003a098c5df801c908b0248e57937c",
        "shard-000001.tar": "814011eeb66fc8383814c77caa3219434b8b0e4ba2157293f7ada9dfc9d97bc8",
        "shard-000002.tar": "62203198e681e2bcc9b11c51959b30997e8d572d9a263d4bf890760b6d17544d",
        "shard-000003.tar": "eb1abd3c40c5008f244a74384e5f903eea6f454d164c5103cb81201ffb72c897",
        "shard-000004.tar": "99cd6b113a3c840f3247185a9368fcb7f5b36590026c9455ffd892d5440bc7ec",
        "shard-000005.tar": "fdfc45504f3d3cc0fa9c9abab38982be47e6009c320c34afab7962c40321c553",
        "shard-000006.tar": "bca8a2952b7d2b94bd695913e5afdce63da4a11b7086db0d9a62ec1379e0d1a8",
        "shard-000007.tar": "c68b162f60b6e8656d0830d29b59b4bd284050e968706f9143a2e3530ddc4f0b",
        "shard-000008.tar": "62a7856305e5f80adbc1418c1e17a4112ba611e45ecf76822cedb6aac1e364f6",
        "templates.npz": "a9d56d29c7d5b89627d1a82d471c9829d1812468d8c2a0f57515168b1bf07aae",
    },
    "vocaset": {
        "shard-000000.tar": "f5069e82e5a6f767fbbea6080485bdfcd7cc8fe78ca08dac46fcdd3f04cd7ede",
        "templates.npz": "83deb000b78e1d40d1cfcfbd8883a01c62b28103ad652c9f21e361c40cf34400",
    },
    "faceformer": {
        "shard-000000.tar": "2ba7403b68c15f9c50575a94a4fc193aefb145b4e2e29872c80ef3316890550a",
        "templates.npz": "9f5a69ab8d2d476ac167a259dfb92429a15c311d57d1307fd239a96fcd666f3a",
    },
    "meshseq": {
        "shard-000000.tar": "4ea96a438a211326b5955cc4d6c110354e813d70797ed8c058735324e34e9faa",
        "templates.npz": "89a179b9acebacf360f31d587cdee8dc128f1f872b0367aa04a4fbb16b544df8",
    },
}


@pytest.mark.parametrize("kind", ["biwi", "biwi-codetalker-float16", "vocaset", "faceformer", "meshseq"])
def test_data_files_are_byte_identical_to_the_reference(kind, tmp_path, tiny_corpus):
    assert _prepared(kind, tmp_path, tiny_corpus) == REFERENCE[kind]
