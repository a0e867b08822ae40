"""Folders of sources (fxh_data/prepare/folder.py): special files are reported without being opened, a
FIFO source does not block, a file too big for memory is one line."""

import json
import os
import socket
import subprocess
import sys
import time

from conftest import corpus_archives
from kit import (
    cli,
    one_line,
)


# --- special files ------------------------------------------------------------------------------------
def test_special_files_in_a_folder_are_reported_without_being_opened(tiny_corpus, tmp_path):
    import tarfile

    corpus = tmp_path / "corpus"
    with tarfile.open(corpus_archives(tiny_corpus)[0]) as tf:
        tf.extractall(corpus, filter="data")
    audio = corpus / "audio"
    audio.mkdir()
    os.mkfifo(audio / "F1_01_cut.wav")  # a reader of this would block forever
    os.symlink("/dev/zero", audio / "F1_02_cut.wav")  # … or never end
    os.symlink("/nonexistent", audio / "F1_39_cut.wav")
    os.symlink("/etc", corpus / "faces" / "linked")
    sock = socket.socket(socket.AF_UNIX)
    sock.bind(str(audio / "F1_41_cut.wav"))
    try:
        t = time.perf_counter()
        r = cli("prepare", str(corpus), "-o", str(tmp_path / "ds"), "--quiet", "--json", timeout=120)
        assert time.perf_counter() - t < 60
    finally:
        sock.close()
    assert r.returncode == 1 and "Traceback" not in r.stderr  # no audio usable: nothing written, nothing kept
    assert not (tmp_path / "ds").exists()
    m = json.loads(r.stdout)
    rejected = {r["source"]: r["message"] for r in m["rejected"] if r["reason"] == "unsafe_member"}
    assert rejected == {"corpus/audio/F1_01_cut.wav": "fifo, not read",
                        "corpus/audio/F1_02_cut.wav": "character device, not read",
                        "corpus/audio/F1_39_cut.wav": "broken symbolic link, not read",
                        "corpus/audio/F1_41_cut.wav": "socket, not read",
                        "corpus/faces/linked": "symbolic link to a folder (not followed), not read"}
    assert m["counts"]["input_sequences"] == m["counts"]["written"] + m["counts"]["skipped"]


def test_a_fifo_given_as_a_source_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "faces01.tgz"
    os.mkfifo(fifo)
    r = cli("prepare", str(fifo), "-o", str(tmp_path / "ds"), timeout=60)
    assert r.returncode == 2 and "fifo, not read" in one_line(r.stderr) and not (tmp_path / "ds").exists()


def test_a_file_too_big_for_memory_is_reported_not_a_traceback(tiny_corpus, tmp_path):
    import resource
    import tarfile

    corpus = tmp_path / "c"
    with tarfile.open(corpus_archives(tiny_corpus)[0]) as tf:
        tf.extractall(corpus, filter="data")
    seq = next(p for p in sorted(corpus.glob("faces/*/*.tar")))
    folder = seq.with_suffix("")
    with tarfile.open(seq) as tf:
        tf.extractall(tmp_path / "x", filter="data")
    folder.mkdir()
    for frame in (tmp_path / "x").rglob("frame_*.vl"):  # loose frames, read whole one by one
        frame.rename(folder / frame.name)
    seq.unlink()  # the loose frames are the sequence now
    os.symlink(os.path.join(tiny_corpus, "rest.tgz"), corpus / "rest.tgz")
    big = sorted(folder.rglob("frame_*.vl"))[0]
    with open(big, "r+b") as f:
        f.truncate(900 << 20)  # sparse: 900 MiB read whole under a 1 GiB address-space limit

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))

    r = subprocess.run([sys.executable, "-m", "fxh_cli.data", "prepare", str(corpus), "-o", str(tmp_path / "ds"),
                        "--quiet", "--jobs", "1", "--json"], capture_output=True, text=True, preexec_fn=limit,
                       env={**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}, timeout=120)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    m = json.load(open(tmp_path / "ds" / "manifest.json"))
    assert [s["reason"] for s in m["skipped"] if s["source"].startswith("c/faces/")] == ["too_large"]
    assert m["counts"]["written"] >= 1
