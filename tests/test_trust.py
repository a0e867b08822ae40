"""Trust under hostile conditions (data side): fxh never deletes or overwrites a file it did not
write, never reports success for corrupt output, never blocks on a special file, keeps names
from the outside world from reaching a terminal raw, and stops cleanly on a signal. Every
situation is built here."""

import json
import os
import signal
import socket
import stat
import subprocess
import sys
import time

import numpy as np
import psutil
import pytest
from conftest import corpus_archives
from kit import (
    file_hashes,
    frames_around,
    noise_audio,
    obj_bytes,
    one_line,
    small_face,
    tar_bytes,
    tree,
    vl_bytes,
    wait_for,
    wav_bytes,
    write_tgz,
)

from fxh_cli.data import main
from fxh_data.dataset.manifest import seal
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.dataset.validate import validate
from fxh_data.prepare.pipeline import PrepareOptions, prepare

OPTS = dict(progress=False, shard_bytes=3_000_000)



def cli(*args, env=None, **kw):
    return subprocess.run([sys.executable, "-m", "fxh_cli.data", *args], capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, **kw)



# --- 1. never delete or overwrite a file fxh did not write -----------------------------------------
def test_a_folder_of_someone_elses_files_is_refused_untouched(tiny_corpus, tmp_path):
    theirs = tmp_path / "theirs"
    (theirs / ".fxh-work").mkdir(parents=True)
    (theirs / "shard-backup.tar").write_bytes(b"my backup")
    (theirs / "shard-000000.tar").write_bytes(b"my shard")
    (theirs / "templates.npz").write_bytes(b"my templates")
    (theirs / "manifest.json").write_text('{"mine": true}')
    (theirs / ".fxh-work" / "notes.txt").write_text("mine")
    before = tree(theirs)
    r = cli("prepare", *corpus_archives(tiny_corpus), "-o", str(theirs), "--quiet")
    assert r.returncode == 2 and "not an fxh dataset folder" in one_line(r.stderr)
    r = cli("prepare", *corpus_archives(tiny_corpus), "-o", str(theirs), "--quiet", "--force")
    assert r.returncode == 2, "--force does not make someone else's folder fxh's"
    assert tree(theirs) == before and sorted(os.listdir(theirs)) == sorted(
        [".fxh-work", "shard-backup.tar", "shard-000000.tar", "templates.npz", "manifest.json"])


def test_files_added_to_an_fxh_dataset_survive_a_rebuild(tiny_corpus, prepared_copy):
    for name in ("shard-backup.tar", "notes.txt"):
        with open(os.path.join(prepared_copy, name), "w") as f:
            f.write("mine")
    r = cli("prepare", *corpus_archives(tiny_corpus), "-o", prepared_copy, "--quiet", "--force", "--shard-mb", "1")
    assert r.returncode == 0, r.stderr
    for name in ("shard-backup.tar", "notes.txt"):
        assert open(os.path.join(prepared_copy, name)).read() == "mine"
    # validate names the extra shard-*.tar (a webdataset glob would read it) and nothing else
    assert validate(prepared_copy).errors == ["shard-backup.tar: shard file not in the manifest (unknown shard)"]


def test_force_checks_every_source_before_touching_the_dataset(tiny_corpus, prepared_copy):
    before = tree(prepared_copy)
    r = cli("prepare", *corpus_archives(tiny_corpus), os.path.join(tiny_corpus, "faces0l.tgz"), "-o", prepared_copy,
            "--quiet", "--force")
    assert r.returncode == 2 and "faces0l.tgz: no such file or folder" in one_line(r.stderr)
    assert tree(prepared_copy) == before and validate(prepared_copy).ok


def test_the_same_command_again_is_up_to_date_and_rewrites_nothing(tiny_corpus, tmp_path):
    out = str(tmp_path / "ds")
    options = ("-o", out, "--quiet", "--shard-mb", "3")
    assert cli("prepare", *corpus_archives(tiny_corpus), *options).returncode == 0
    before = tree(out)
    r = cli("prepare", *reversed(corpus_archives(tiny_corpus)), *options, "--jobs", "1")
    assert r.returncode == 0 and "up to date" in r.stdout, r.stderr  # source order and --jobs do not matter
    assert tree(out) == before


def test_another_command_on_a_finished_dataset_names_what_differs(tiny_corpus, tmp_path):
    out = str(tmp_path / "ds")
    archives = corpus_archives(tiny_corpus)
    assert cli("prepare", *archives, "-o", out, "--quiet").returncode == 0
    before = tree(out)
    r = cli("prepare", *archives[:-1], "-o", out, "--quiet")
    assert r.returncode == 2 and "sources" in one_line(r.stderr) and "--force" in r.stderr
    r = cli("prepare", *archives, "-o", out, "--quiet", "--float16", "--tolerance", "0.5")
    line = one_line(r.stderr)
    assert r.returncode == 2 and "vertex_dtype 'float16' instead of 'float32'" in line and "tolerance_s 0.5" in line
    os.utime(archives[0], ns=(1, 1))  # an input changed since (its size and mtime say so)
    try:
        r = cli("prepare", *archives, "-o", out, "--quiet")
        assert r.returncode == 2 and "inputs changed since: faces01.tgz" in one_line(r.stderr)
    finally:
        os.utime(archives[0])
    assert tree(out) == before


def test_a_failed_run_on_a_new_folder_leaves_nothing_behind(tiny_corpus, tmp_path):
    out = tmp_path / "new"
    r = cli("prepare", "/nonexistent", "-o", str(out))
    assert r.returncode == 2 and "/nonexistent: no such file or folder" in one_line(r.stderr)
    assert not out.exists()
    inside = os.path.join(tiny_corpus, "prepared")  # an output inside its own source folder
    r = cli("prepare", tiny_corpus, "-o", inside)
    assert r.returncode == 2 and "inside the source folder" in one_line(r.stderr) and not os.path.exists(inside)


def test_export_and_preview_never_replace_a_file_they_did_not_write(prepared, tmp_path):
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "wav").mkdir()
    (theirs / "wav" / "F1_01.wav").write_bytes(b"mine")
    before = tree(theirs)
    assert main(["export", prepared, "-o", str(theirs), "--quiet"]) == 2
    assert tree(theirs) == before
    mine = tmp_path / "mine.pc2"
    mine.write_bytes(b"mine")
    key = json.load(open(os.path.join(prepared, "manifest.json")))["samples"][0]["key"]
    assert main(["export", prepared, "--format", "pc2", "--key", key, "-o", str(mine)]) == 2
    assert mine.read_bytes() == b"mine"
    assert main(["export", prepared, "--format", "pc2", "--key", key, "-o", str(mine), "--force"]) == 0
    assert mine.read_bytes()[:12] == b"POINTCACHE2\0"
    # an export folder is fxh's own: exporting again (another naming) replaces its own files only
    out = str(tmp_path / "ff")
    assert main(["export", prepared, "-o", out, "--quiet"]) == 0
    first = set(tree(out))
    assert main(["export", prepared, "-o", out, "--quiet", "--naming", "codetalker"]) == 0
    now = set(tree(out))
    assert not {p for p in first - now if not p.startswith("wav/") and not p.startswith("vertices_npy/")}
    assert all("_e" in p for p in now if p.startswith("wav/")), "the faceXhubert-named files were not cleared"


def test_force_never_replaces_a_symlink_a_pipe_or_a_folder(prepared, tmp_path, capsys):
    """A rename over the output path would replace whatever is there, so --force replaces regular
    files only: a symlink (to /dev/stdout, say), a fifo and a device stay, refused in one line
    naming the option; an existing folder as a single-file -o is refused, not written beside."""
    key = json.load(open(os.path.join(prepared, "manifest.json")))["samples"][0]["key"]
    target = tmp_path / "target.txt"
    target.write_bytes(b"theirs")
    link, fifo = tmp_path / "link.png", tmp_path / "fifo.png"
    link.symlink_to(target)
    os.mkfifo(fifo)
    for out in (link, fifo, "/dev/null"):
        capsys.readouterr()
        assert main(["inspect", prepared, "--plot", str(out), "--force"]) == 2
        line = one_line(capsys.readouterr().err)
        assert "not a regular file" in line and "--plot" in line, line
    assert os.path.islink(link) and target.read_bytes() == b"theirs" and stat.S_ISFIFO(os.lstat(fifo).st_mode)
    folder = tmp_path / "exo"
    folder.mkdir()
    for args in (["export", prepared, "--format", "pc2", "--key", key], ["preview", prepared, "--key", key]):
        assert main([*args, "-o", str(folder), "--force"]) == 2
        assert "is a folder" in one_line(capsys.readouterr().err)
    assert sorted(os.listdir(tmp_path)) == ["exo", "fifo.png", "link.png", "target.txt"]


def test_predictions_beyond_float32_or_of_the_wrong_length_are_refused_everywhere(prepared, tmp_path, capsys):
    """export/preview --npy and fxh-eval --predictions read predictions with one check: NaN, inf
    and float64 values that overflow float32 are one line, nothing written; preview refuses a
    prediction whose length is not its --key's."""
    ds = PreparedDataset(prepared)
    key = ds.split("train")[0]
    s = ds[key]
    raw = ds.to_raw(s.subject, s.vertices, s.framestats).astype(np.float64)
    for name, values in (("nan", np.full_like(raw, np.nan)), ("huge", raw * 1e300)):
        path = tmp_path / f"{name}.npy"
        np.save(path, values)
        for args in (["export", prepared, "--format", "pc2", "--npy", str(path), "-o", str(tmp_path / "out.pc2")],
                     ["preview", prepared, "--npy", str(path), "-o", str(tmp_path / "out.mp4")]):
            capsys.readouterr()
            assert main(args) == 2
            assert "not finite in float32" in one_line(capsys.readouterr().err)
    short = tmp_path / "short.npy"
    np.save(short, raw[:-1])
    assert main(["preview", prepared, "--key", key, "--npy", str(short), "-o", str(tmp_path / "out.mp4")]) == 2
    assert f"but {key} has {len(raw)}" in one_line(capsys.readouterr().err)
    assert sorted(os.listdir(tmp_path)) == ["huge.npy", "nan.npy", "short.npy"]


# --- 2. never report success for corrupt output ----------------------------------------------------
def test_two_runs_on_one_folder_at_once_never_mix(tiny_corpus, prepared, tmp_path):
    out = str(tmp_path / "ds")
    args = ["prepare", *corpus_archives(tiny_corpus), "-o", out, "--quiet", "--shard-mb", "3", "--jobs", "2"]
    first = subprocess.Popen([sys.executable, "-m", "fxh_cli.data", *args], stderr=subprocess.PIPE, text=True,
                             env={**os.environ, "FXH_CRASH_AT": "task:1:stall"}, start_new_session=True)
    try:
        wait_for(lambda: os.path.isdir(os.path.join(out, ".fxh-work", "tasks"))
                  and os.listdir(os.path.join(out, ".fxh-work", "tasks")))
        r = cli(*args, "--recipe", "isotropic")
        assert r.returncode == 2 and "another fxh command is writing" in one_line(r.stderr)
        r = cli(*args)
        assert r.returncode == 2 and "another fxh command is writing" in one_line(r.stderr)
    finally:
        first.send_signal(signal.SIGTERM)
        first.wait(30)
    assert cli(*args).returncode == 0
    assert file_hashes(out) == file_hashes(prepared)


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


def test_validate_cross_checks_the_statistics(prepared_copy):
    path = os.path.join(prepared_copy, "manifest.json")
    m = json.load(open(path))
    subject = next(iter(m["normalisation"]["subjects"]))
    stats = m["normalisation"]["subjects"][subject]
    stats["scale"] = [10 * x for x in stats["scale"]]
    with open(path, "w") as f:
        json.dump(seal(m), f)  # a consistent checksum: only the statistics are wrong
    rep = validate(prepared_copy)
    assert not rep.ok and any(f"statistics of {subject} are not those of its raw template" in e for e in rep.errors)


# --- 3. special files, names from the outside world, numeric options ------------------------------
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


def test_names_with_control_characters_and_non_utf8_bytes_are_escaped(tiny_corpus, tmp_path):
    import tarfile

    corpus = tmp_path / "corpus"
    with tarfile.open(corpus_archives(tiny_corpus)[0]) as tf:
        tf.extractall(corpus, filter="data")
    os.symlink(os.path.join(tiny_corpus, "rest.tgz"), corpus / "rest.tgz")  # the audio: samples get written
    evil = "faces/F1/\x1b]0;pwned\x07\x1b[2J.vl"
    (corpus / "faces" / "F1" / "\x1b]0;pwned\x07\x1b[2J.vl").write_bytes(b"x")
    (corpus / "faces" / "F1" / "01" / "frame_\x1b[31m.vl").parent.mkdir(parents=True, exist_ok=True)
    (corpus / "faces" / "F1" / "01" / "frame_\x1b[31m.vl").write_bytes(b"x")
    os.makedirs(os.fsencode(corpus / "audio"), exist_ok=True)
    with open(os.path.join(os.fsencode(corpus / "audio"), b"F1_\xff\xfe_cut.wav"), "wb") as f:
        f.write(b"x")
    with open(os.path.join(os.fsencode(corpus), b"notes-\xe9.txt"), "wb") as f:
        f.write(b"x")
    r = cli("prepare", str(corpus), "-o", str(tmp_path / "ds"))
    for stream in (r.stdout, r.stderr):
        assert "\x1b" not in stream and "\x07" not in stream
    assert "Traceback" not in r.stderr
    raw = (tmp_path / "ds" / "manifest.json").read_bytes()
    m = json.loads(raw.decode("utf-8"))  # valid UTF-8 JSON
    text = json.dumps(m)
    assert "F1_\\\\xff\\\\xfe_cut.wav" in text and "notes-\\\\xe9.txt" in text
    assert "\\\\x1b[31m" in text and evil not in text


@pytest.mark.parametrize("args", [
    ["prepare", "SRC", "-o", "OUT", "--shard-mb", "inf"], ["prepare", "SRC", "-o", "OUT", "--shard-mb", "0"],
    ["prepare", "SRC", "-o", "OUT", "--tolerance", "nan"], ["prepare", "SRC", "-o", "OUT", "--tolerance", "-1"],
    ["prepare", "SRC", "-o", "OUT", "--jobs", "0"], ["prepare", "SRC", "-o", "OUT", "--fps", "0"],
    ["prepare", "SRC", "-o", "OUT", "--fps", "-25"], ["prepare", "SRC", "-o", "OUT", "--source-fps", "0"],
    ["synth", "OUT", "--seconds", "-1"], ["synth", "OUT", "--subjects", "F9"], ["synth", "OUT", "--subjects", "0"],
    ["synth", "OUT", "--sentences", "0-3"], ["synth", "OUT", "--sentences", "x"],
    ["validate", "SRC", "--jobs", "-2"], ["preview", "SRC", "--key", "F1_01", "-o", "OUT", "--size", "0"],
    ["prepare", "SRC", "-o", "OUT", "--jobs", "99999999999999999999"], ["synth", "OUT", "--seconds", "1e20"],
    ["preview", "SRC", "--key", "F1_01", "-o", "OUT", "--size", "99999"]])
def test_numeric_options_are_checked_before_anything_is_written(args, tiny_corpus, tmp_path):
    out = str(tmp_path / "out")
    args = [out if a == "OUT" else tiny_corpus if a == "SRC" else a for a in args]
    r = cli(*args)
    assert r.returncode == 2 and "error: argument" in one_line(r.stderr)
    assert not os.path.exists(out)


# --- 4. signals --------------------------------------------------------------------------------------

@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_prepare_and_its_workers_then_the_rerun_resumes(sig, tiny_corpus, prepared, tmp_path):
    out = str(tmp_path / "ds")
    args = ["prepare", *corpus_archives(tiny_corpus), "-o", out, "--quiet", "--shard-mb", "3", "--jobs", "2"]
    proc = subprocess.Popen([sys.executable, "-m", "fxh_cli.data", *args], stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "FXH_CRASH_AT": "task:1:stall"}, start_new_session=True)
    tasks = os.path.join(out, ".fxh-work", "tasks")
    wait_for(lambda: os.path.isdir(tasks) and os.listdir(tasks))  # a worker stalls after its first task
    workers = psutil.Process(proc.pid).children(recursive=True)
    assert workers
    t = time.perf_counter()
    proc.send_signal(sig)  # to the parent alone, as `kill` and service managers do
    _, err = proc.communicate(timeout=30)
    assert time.perf_counter() - t < 10
    assert proc.returncode == 128 + sig
    assert one_line(err) == (f"fxh-data prepare: interrupted ({signal.Signals(sig).name}); "
                             "rerun the same command to resume")
    gone, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive, "orphaned workers"
    r = cli(*args)
    assert r.returncode == 0, r.stderr
    assert file_hashes(out) == file_hashes(prepared)


def test_sigterm_stops_validate_and_export(prepared, tmp_path):
    for args, point, hint in ((["validate", prepared, "--jobs", "1", "--quiet"], "check", ""),
                              (["export", prepared, "-o", str(tmp_path / "ff"), "--quiet"], "export",
                               "; rerun the same command to finish")):
        proc = subprocess.Popen([sys.executable, "-m", "fxh_cli.data", *args], stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True,
                                env={**os.environ, "FXH_CRASH_AT": f"{point}:1:stall"}, start_new_session=True)
        time.sleep(0.05)
        wait_for(lambda proc=proc: proc.poll() is None and _stalled(proc.pid))
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 143 and one_line(err) == f"fxh-data {args[0]}: interrupted (SIGTERM){hint}"
    assert main(["export", prepared, "-o", str(tmp_path / "ff"), "--quiet"]) == 0  # resumes into its own folder


def _stalled(pid):
    """The process sleeps at its stall point (no CPU for a moment)."""
    p = psutil.Process(pid)
    a = p.cpu_times()
    time.sleep(0.3)
    b = p.cpu_times()
    return (b.user + b.system) - (a.user + a.system) < 0.01


def test_subject_names_from_pickles_and_file_names_cannot_escape_into_keys(tmp_path):
    from kit import write_vocaset

    pcm = (np.sin(np.arange(22000) / 9.0) * 9000).astype(np.int16)
    folder = tmp_path / "voca"
    write_vocaset(str(folder), {("FaceTalk_170728_03272_TA", "sentence01"): (20, 0.34)},
                  extra_index={"../../evil": {"sentence02": {1: 0}}, "a.b": {"sentence02": {1: 0}}},
                  extra_audio={"../../evil": {"sentence02": {"audio": pcm, "sample_rate": 22000}}})
    m = prepare([str(folder)], str(tmp_path / "ds"), PrepareOptions(corpus="vocaset", **OPTS)).manifest
    assert [s.key for s in m.samples] == ["FaceTalk_170728_03272_TA_01"]
    bad = {r.source for r in m.rejected if r.reason == "unknown_name" and "is not usable" in r.message}
    assert bad == {"voca/subj_seq_to_idx.pkl[../../evil]", "voca/subj_seq_to_idx.pkl[a.b]",
                   "voca/raw_audio_fixed.pkl[../../evil]"}
    ff = tmp_path / "ff"
    (ff / "wav").mkdir(parents=True)
    (ff / "wav" / "F.1_01.wav").write_bytes(b"x")
    m = prepare([str(ff)], str(tmp_path / "ds2"), PrepareOptions(corpus="faceformer", **OPTS)).manifest
    assert [r.source for r in m.rejected if r.reason == "unknown_name"] == ["ff/wav/F.1_01.wav"]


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


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_workers_die_with_their_parent_even_by_sigkill(tiny_corpus, tmp_path):
    out = str(tmp_path / "ds")
    proc = subprocess.Popen([sys.executable, "-m", "fxh_cli.data", "prepare", *corpus_archives(tiny_corpus), "-o", out,
                             "--quiet", "--jobs", "2"], stderr=subprocess.DEVNULL,
                            env={**os.environ, "FXH_CRASH_AT": "task:1:stall"}, start_new_session=True)
    tasks = os.path.join(out, ".fxh-work", "tasks")
    wait_for(lambda: os.path.isdir(tasks) and os.listdir(tasks))
    workers = psutil.Process(proc.pid).children(recursive=True)
    proc.kill()  # the parent alone: no handler runs, nobody terminates the workers
    proc.wait()
    _, alive = psutil.wait_procs(workers, timeout=10)
    assert workers and not alive, "orphaned workers"


# --- found by trying it as a hostile user ----------------------------------------------------------
def test_the_same_sources_spelt_another_way_are_the_same_command(tiny_corpus, tmp_path):
    import tarfile

    corpus = tmp_path / "c"
    with tarfile.open(corpus_archives(tiny_corpus)[0]) as tf:
        tf.extractall(corpus, filter="data")
    for name in ("faces02.tgz", "faces03.tgz", "rest.tgz"):
        os.symlink(os.path.join(tiny_corpus, name), corpus / name)
    assert cli("prepare", "c", "-o", "ds", "--quiet", cwd=tmp_path).returncode == 0
    before = tree(tmp_path / "ds")
    for spelling in (["./c"], [str(corpus) + "/"], ["c/"]):
        r = cli("prepare", *spelling, "-o", str(tmp_path / "ds") + "/", "--quiet", cwd=tmp_path)
        assert r.returncode == 0 and "up to date" in r.stdout, r.stderr
    assert tree(tmp_path / "ds") == before


def test_validate_names_any_extra_shard_and_forged_sample_fields(prepared_copy):
    import shutil

    shutil.copyfile(os.path.join(prepared_copy, "shard-000000.tar"), os.path.join(prepared_copy, "shard-0000001.tar"))
    assert validate(prepared_copy).errors == ["shard-0000001.tar: shard file not in the manifest (unknown shard)"]
    os.remove(os.path.join(prepared_copy, "shard-0000001.tar"))
    path = os.path.join(prepared_copy, "manifest.json")
    m = json.load(open(path))
    m["samples"][0]["mismatch_s"] = 0.9
    with open(path, "w") as f:
        json.dump(seal(m), f)
    assert any(".json: mismatch_s = " in e for e in validate(prepared_copy).errors)


def test_a_damaged_templates_file_is_one_line(prepared_copy, tmp_path):
    from fxh_data.dataset.reader import PreparedDataset
    from fxh_data.errors import DatasetError

    np.save(os.path.join(prepared_copy, "templates.npz"), np.zeros(3))
    os.replace(os.path.join(prepared_copy, "templates.npz.npy"), os.path.join(prepared_copy, "templates.npz"))
    with pytest.raises(DatasetError, match="not an .npz archive of templates"):
        PreparedDataset(prepared_copy)


def test_outputs_never_land_inside_the_dataset_they_read(prepared, tmp_path):
    before = tree(prepared)
    key = json.load(open(os.path.join(prepared, "manifest.json")))["samples"][0]["key"]
    for args in (["export", prepared, "-o", os.path.join(prepared, "sub"), "--quiet"],
                 ["export", prepared, "--format", "pc2", "--key", key, "-o", os.path.join(prepared, "manifest.json"),
                  "--force"],
                 ["preview", prepared, "--key", key, "-o", os.path.join(prepared, "x.mp4"), "--force"]):
        assert main(args) == 2, args
    assert tree(prepared) == before


def test_synth_again_into_its_own_corpus_leaves_no_archive_of_the_earlier_one(tmp_path):
    from fxh_data.prepare.synth import SynthOptions, synth

    out = str(tmp_path / "c")
    synth(out, SynthOptions(subjects=("F1", "M3"), sentences=(1,), seconds=0.2), progress=False)
    assert "faces02.tgz" in os.listdir(out)
    synth(out, SynthOptions(subjects=("F1",), sentences=(1,), seconds=0.2), progress=False)
    assert sorted(n for n in os.listdir(out) if n.endswith(".tgz")) == ["faces01.tgz", "rest.tgz"]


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
