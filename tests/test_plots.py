"""``inspect --plot``: a real PNG, written atomically, of numbers that equal an independent computation
from the shards' own members (read with tarfile and numpy, not fxh's reader)."""

import io
import json
import os
import tarfile

import numpy as np
import pytest

pytest.importorskip("matplotlib")
from conftest import corpus_archives  # noqa: E402
from PIL import Image  # noqa: E402  (matplotlib depends on Pillow)

from fxh_cli.data import main  # noqa: E402
from fxh_data import assets  # noqa: E402
from fxh_data.errors import DatasetError  # noqa: E402
from fxh_data.exports.plots import plot_summary, regions, write_plot  # noqa: E402
from fxh_data.prepare.pipeline import PrepareOptions, prepare  # noqa: E402

PNG_SIZE = (1200, 800)
BINS = 20
FLIP = np.array([1.0, -1.0, -1.0])  # codetalker's rotation by π about x


@pytest.fixture(scope="module")
def codetalker_f16(tiny_corpus, tmp_path_factory) -> str:
    out = str(tmp_path_factory.mktemp("ct16") / "ds")
    prepare(corpus_archives(tiny_corpus), out, PrepareOptions(progress=False, recipe="codetalker",
                                                              vertex_dtype="float16"))
    return out


def members(folder: str) -> dict[str, dict]:
    """key → member → decoded content, from every shard, with tarfile."""
    out: dict = {}
    for name in sorted(n for n in os.listdir(folder) if n.startswith("shard-")):
        with tarfile.open(os.path.join(folder, name)) as tf:
            for m in tf.getmembers():
                key, member = m.name.split(".", 1)
                data = tf.extractfile(m).read()
                out.setdefault(key, {})[member] = (json.loads(data) if member == "json"
                                                   else np.load(io.BytesIO(data), allow_pickle=False))
    return out


def region_lists() -> dict[str, np.ndarray]:
    def read(name):
        with open(os.path.join(assets.ROOT, "biwi_regions", f"{name}.txt")) as f:
            return [int(x) for x in f.read().split(",")]

    lips, upper = read("lve"), read("fdd")
    rest = sorted(set(range(23370)) - set(lips) - set(upper))
    return {"lips": np.array(lips), "upper face": np.array(upper), "rest": np.array(rest)}


def raw_frames(sample: dict, manifest: dict, templates) -> np.ndarray:
    """The sample's frames in raw units, by the formulas of the README's dataset format."""
    subject = sample["json"]["subject"]
    stats = manifest["normalisation"]["subjects"][subject]
    if "offsets.npy" in sample:
        v = sample["offsets.npy"].astype(np.float32) + templates[f"{subject}.normalised"]
    else:
        v = sample["vertices.npy"]
    v = v.astype(np.float64)
    if "framestats.npy" in sample:  # codetalker: each frame's own mean and sqrt(area), then the rotation undone
        fs = sample["framestats.npy"]
        return (v * fs[:, None, 3:4] + fs[:, None, :3]) * FLIP
    return v * np.array(stats["scale"]) + np.array(stats["mean"])


@pytest.mark.parametrize("dataset", ["prepared", "codetalker_f16"])
def test_the_numbers_plotted_equal_an_independent_computation(dataset, request):
    folder = request.getfixturevalue(dataset)
    summary = plot_summary(folder)
    with open(os.path.join(folder, "manifest.json")) as f:
        manifest = json.load(f)
    samples = members(folder)
    keys = sorted(samples)
    meta = [samples[k]["json"] for k in keys]
    assert summary["keys"] == keys

    seconds = {}
    for m in meta:
        seconds[m["subject"]] = seconds.get(m["subject"], 0) + m["frames"]
    assert summary["subject_seconds"] == {s: n / 25 for s, n in seconds.items()}

    frames = [m["frames"] for m in meta]
    lo, hi = min(frames), max(frames)
    assert hi - lo < BINS  # one bin per frame count
    assert summary["frames"]["values"] == frames
    assert summary["frames"]["edges"] == [lo - 0.5 + i for i in range(hi - lo + 2)]
    assert summary["frames"]["counts"] == [frames.count(n) for n in range(lo, hi + 1)]

    mismatch = [m["mismatch_s"] for m in meta]
    h = summary["mismatch_s"]
    assert h["values"] == mismatch and h["tolerance_s"] == PrepareOptions().tolerance_s
    assert h["edges"] == np.linspace(min(mismatch), max(mismatch), BINS + 1).tolist()
    edges = h["edges"]
    expected = [sum(1 for x in mismatch if edges[i] <= x < edges[i + 1] or (i == BINS - 1 and x == edges[-1]))
                for i in range(BINS)]
    assert h["counts"] == expected and sum(expected) == len(mismatch)

    parts = region_lists()
    assert summary["displacement"]["regions"] == {"lips": 4996, "upper face": 7784, "rest": 23370 - 4996 - 7784}
    with np.load(os.path.join(folder, "templates.npz")) as z:
        templates = {k: z[k] for k in z.files}
    for key in keys:
        sample = samples[key]
        template = templates[f"{sample['json']['subject']}.raw"]
        distance = np.linalg.norm(raw_frames(sample, manifest, templates) - template, axis=-1)
        want = {name: float(distance[:, idx].mean()) for name, idx in parts.items()}
        assert summary["displacement"]["per_sample"][key] == want, key
        assert want["lips"] > want["rest"] > 0  # the synthetic corpus moves its lips most


def test_other_topologies_have_one_region_of_all_vertices():
    (name, idx), = regions(5023).items()
    assert name == "all vertices" and np.array_equal(idx, np.arange(5023))


def test_the_png_is_real_of_its_size_and_replaced_only_by_rename(prepared, tmp_path):
    out = tmp_path / "look.png"
    out.write_bytes(b"an older picture")
    os.link(out, tmp_path / "older.png")  # a second name for the file as it was
    with pytest.raises(DatasetError, match="exists"):
        write_plot(prepared, str(out))
    assert out.read_bytes() == b"an older picture"
    summary = write_plot(prepared, str(out), force=True)
    with Image.open(out) as img:
        assert img.format == "PNG" and img.size == PNG_SIZE
        img.verify()
    # written under another name and renamed over the old one: the old file is intact under its other name
    assert (tmp_path / "older.png").read_bytes() == b"an older picture"
    assert sorted(os.listdir(tmp_path)) == ["look.png", "older.png"]  # no temporary left behind
    assert summary["keys"] == plot_summary(prepared)["keys"]


def test_inspect_plot_on_the_command_line(prepared, tmp_path, capsys):
    png = tmp_path / "sub" / "overview.png"
    out = str(png)
    assert main(["inspect", prepared, "--plot", out]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    with Image.open(out) as img:
        assert img.format == "PNG" and img.size == PNG_SIZE
    before = png.read_bytes()
    assert main(["inspect", prepared, "--plot", out]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "exists" in err[0] and "--force" in err[0]
    assert png.read_bytes() == before
    assert main(["inspect", prepared, "--plot", out, "--force", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["total"]["samples"] == len(plot_summary(prepared)["keys"])
    listing = sorted(os.listdir(prepared))
    assert main(["inspect", prepared, "--plot", os.path.join(prepared, "inside.png")]) == 2
    assert sorted(os.listdir(prepared)) == listing  # nothing written into the dataset
