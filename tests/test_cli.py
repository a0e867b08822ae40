import json
import os
import subprocess
import sys

from fxh_cli.data import main


def test_help_has_examples(capsys):
    for cmd in ([], ["prepare"], ["synth"]):
        try:
            main(cmd + ["--help"])
        except SystemExit as e:
            assert e.code == 0
        out = capsys.readouterr().out
        assert "examples:" in out or "full BIWI scale" in out


def test_user_error_is_one_line_without_traceback(tmp_path):
    r = subprocess.run([sys.executable, "-m", "fxh_cli.data", "prepare", str(tmp_path / "nope.tgz"),
                        "-o", str(tmp_path / "out")], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "nope.tgz: no such file or folder" in r.stderr
    assert "Traceback" not in r.stderr


def test_inspect_json_and_text(prepared, capsys):
    assert main(["inspect", prepared, "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["synthetic"] is True
    assert sum(v["samples"] for v in s["subjects"].values()) == s["total"]["samples"] == s["counts"]["written"]
    assert s["skipped_by_reason"] == {"missing_scan": 2}
    assert main(["inspect", prepared]) == 0
    out = capsys.readouterr().out
    assert out.startswith("SYNTHETIC ") and "splits faceXhubert (default)" in out


def test_end_to_end_console_scripts(tmp_path):
    """The installed entry point: synth → prepare → validate, as the README runs it."""
    exe = os.path.join(os.path.dirname(sys.executable), "fxh-data")
    corpus, out = str(tmp_path / "c"), str(tmp_path / "d")
    r = subprocess.run([exe, "synth", corpus, "--subjects", "F2", "--sentences", "1,41", "--seconds", "0.2", "--quiet"],
                       capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("SYNTHETIC")
    archives = sorted(os.path.join(corpus, n) for n in os.listdir(corpus) if n.endswith(".tgz"))
    r = subprocess.run([exe, "prepare", *archives, "-o", out, "--jobs", "2", "--quiet"], capture_output=True, text=True)
    assert r.returncode == 0 and "2 of 2 sequences written" in r.stdout, r.stderr
    r = subprocess.run([exe, "validate", out, "--quiet"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("OK")


def test_every_command_has_a_version_and_python_m_fxh_data_works():
    from fxh_data import __version__

    exe = os.path.dirname(sys.executable)
    for cmd in (["fxh-data"], ["fxh-data", "prepare"], ["fxh-train"], ["fxh-predict"], ["fxh-eval"]):
        r = subprocess.run([os.path.join(exe, cmd[0]), *cmd[1:], "--version"], capture_output=True, text=True)
        assert r.returncode == 0 and r.stdout.strip().endswith(f"(fxh) {__version__}"), (cmd, r.stderr)
    r = subprocess.run([sys.executable, "-m", "fxh_data", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == f"fxh-data (fxh) {__version__}"
