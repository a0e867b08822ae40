"""validate passes a good dataset and fails (exit 1, naming the fault) on every kind of damage."""

import json
import os

import numpy as np
import pytest

from fxh_cli.data import main
from fxh_data.dataset.manifest import seal
from fxh_data.dataset.validate import validate


def run(capsys, *args):
    code = main(list(args))
    return code, capsys.readouterr().out


def shard_path(folder, i=0):
    return os.path.join(folder, f"shard-{i:06d}.tar")


def test_good_dataset_passes(prepared, capsys):
    code, out = run(capsys, "validate", prepared, "--quiet")
    assert code == 0 and out.startswith("OK ")
    code, out = run(capsys, "validate", prepared, "--json")
    rep = json.loads(out)
    assert code == 0 and rep["ok"] and rep["errors"] == [] and rep["checked"]["samples"] > 0


def flip(path, pos):
    with open(path, "r+b") as f:
        f.seek(pos)
        b = f.read(1)
        f.seek(pos)
        f.write(bytes([b[0] ^ 0x01]))


@pytest.mark.parametrize("where", ["tar header", "npy header", "vertex data", "audio data", "json", "end block"])
def test_flipped_byte_fails(prepared_copy, capsys, where):
    m = json.load(open(os.path.join(prepared_copy, "manifest.json")))
    s = m["samples"][0]
    pos = {"tar header": 100, "npy header": s["members"]["vertices.npy"]["offset"] + 20,
           "vertex data": s["members"]["vertices.npy"]["data_offset"] + 4097,
           "audio data": s["members"]["audio.npy"]["data_offset"] + 9,
           "json": s["members"]["json"]["offset"] + 3,
           "end block": m["shards"][0]["size"] - 10}[where]
    flip(shard_path(prepared_copy), pos)
    code, out = run(capsys, "validate", prepared_copy, "--quiet")
    assert code == 1
    assert "shard-000000.tar: sha256 differs" in out


def test_truncated_shard_fails(prepared_copy, capsys):
    p = shard_path(prepared_copy, 1)
    os.truncate(p, os.path.getsize(p) - 1000)
    code, out = run(capsys, "validate", prepared_copy, "--quiet")
    assert code == 1 and "shard-000001.tar:" in out and "truncated" in out


def test_missing_shard_fails(prepared_copy, capsys):
    os.remove(shard_path(prepared_copy, 1))
    code, out = run(capsys, "validate", prepared_copy, "--quiet")
    assert code == 1 and "shard-000001.tar: missing" in out


def test_unknown_extra_shard_fails(prepared_copy, capsys):
    with open(shard_path(prepared_copy, 99), "wb") as f:
        f.write(b"\0" * 1024)
    code, out = run(capsys, "validate", prepared_copy, "--quiet")
    assert code == 1 and "shard-000099.tar: shard file not in the manifest" in out


def _edit_manifest(folder, edit):
    path = os.path.join(folder, "manifest.json")
    m = json.load(open(path))
    edit(m)
    with open(path, "w") as f:
        json.dump(m, f)


@pytest.mark.parametrize("edit, needle", [
    (lambda m: m["samples"][0].update(frames=m["samples"][0]["frames"] + 1), "audio samples"),
    (lambda m: m["samples"][0]["members"]["audio.npy"].update(offset=10**9), "outside the shard"),
    (lambda m: m["samples"][0]["members"]["vertices.npy"].update(sha256="0" * 64), "vertices.npy: sha256 differs"),
    (lambda m: m["splits"]["faceXhubert"]["train"].pop(), "split preset faceXhubert"),
    (lambda m: m["counts"].update(skipped=0), "counts"),
    (lambda m: m.update(fps=30), "samples_per_frame 640 is not 16000 / 30"),
    (lambda m: m.update(fps=0), "schema"),
    (lambda m: m["templates"].update(sha256="f" * 64), "templates.npz"),
])
def test_edited_manifest_fails(prepared_copy, capsys, edit, needle):
    _edit_manifest(prepared_copy, edit)
    code, out = run(capsys, "validate", prepared_copy, "--quiet")
    assert code == 1 and needle in out


def test_manifest_not_json_fails(prepared_copy, capsys):
    with open(os.path.join(prepared_copy, "manifest.json"), "r+b") as f:
        f.write(b"}")
    code, out = run(capsys, "validate", prepared_copy, "--quiet")
    assert code == 1 and "not valid JSON" in out


def test_validate_survives_python_O(prepared_copy):
    """Invariants are not asserts: under -O a damaged dataset still fails."""
    import subprocess
    import sys

    os.remove(shard_path(prepared_copy, 0))
    r = subprocess.run([sys.executable, "-O", "-m", "fxh_cli.data", "validate", prepared_copy, "--quiet"],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "missing" in r.stdout


# --- validate catches any single flipped byte ---------------------------------------------------
def _positions(path, n, rng):
    size = os.path.getsize(path)
    return sorted({0, 100, 148, 511, 512, size - 1, size - 600, *rng.integers(0, size, n).tolist()})


def test_any_flipped_byte_fails_validate(prepared_copy):
    rng = np.random.default_rng(0)
    m = json.load(open(os.path.join(prepared_copy, "manifest.json")))
    s = m["samples"][0]["members"]
    targets = {"shard-000000.tar": _positions(os.path.join(prepared_copy, "shard-000000.tar"), 40, rng)
               + [s["vertices.npy"]["offset"] + 10, s["vertices.npy"]["data_offset"], s["json"]["offset"] + 1,
                  s["audio.npy"]["data_offset"] - 1],
               "manifest.json": _positions(os.path.join(prepared_copy, "manifest.json"), 60, rng),
               "templates.npz": _positions(os.path.join(prepared_copy, "templates.npz"), 10, rng)}
    checked = 0
    for name, positions in targets.items():
        path = os.path.join(prepared_copy, name)
        for pos in positions:
            with open(path, "r+b") as f:
                f.seek(pos)
                b = f.read(1)
                f.seek(pos)
                f.write(bytes([b[0] ^ 0x01]))
            rep = validate(prepared_copy)
            assert not rep.ok, f"{name} byte {pos} flipped, validate passed"
            assert any(name in e or "manifest" in e for e in rep.errors), rep.errors
            with open(path, "r+b") as f:  # restore
                f.seek(pos)
                f.write(b)
            checked += 1
    assert validate(prepared_copy).ok and checked >= 100


def test_index_pointing_outside_its_shard_fails(prepared_copy):
    from fxh_data.dataset.manifest import seal

    path = os.path.join(prepared_copy, "manifest.json")
    m = json.load(open(path))
    m["samples"][-1]["members"]["vertices.npy"]["offset"] = m["shards"][-1]["size"] + 4096
    with open(path, "w") as f:
        json.dump(seal(m), f)  # a consistent checksum: only the index is wrong
    rep = validate(prepared_copy)
    assert not rep.ok and any("outside the shard" in e for e in rep.errors)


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
