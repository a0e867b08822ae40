"""The output folder (fxh_data/io/outdir.py) against hostile situations: fxh never deletes or
overwrites a file it did not write, never mixes two runs on one folder, and a rerun of the same
command is up to date."""

import json
import os
import signal
import stat
import subprocess
import sys

from conftest import corpus_archives
from kit import (
    cli,
    file_hashes,
    one_line,
    tree,
    wait_for,
)

from fxh_cli.data import main
from fxh_data.dataset.validate import validate


# --- never delete or overwrite a file fxh did not write -----------------------------------------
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


# --- never report success for corrupt output ----------------------------------------------------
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


def test_outputs_never_land_inside_the_dataset_they_read(prepared, tmp_path):
    before = tree(prepared)
    key = json.load(open(os.path.join(prepared, "manifest.json")))["samples"][0]["key"]
    for args in (["export", prepared, "-o", os.path.join(prepared, "sub"), "--quiet"],
                 ["export", prepared, "--format", "pc2", "--key", key, "-o", os.path.join(prepared, "manifest.json"),
                  "--force"],
                 ["preview", prepared, "--key", key, "-o", os.path.join(prepared, "x.mp4"), "--force"]):
        assert main(args) == 2, args
    assert tree(prepared) == before
