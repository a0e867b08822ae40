"""Weights and parameters through the data path (schema 4): a table of ARKit-52 ``.npy`` weights,
one row with its columns in another order, prepares, validates and reads back equal to the source
reordered by name; every bad channel, value or representation costs its row only, with one line
naming the file and the channel; validate refuses a metadata member whose channel order differs
from the manifest's; schema-3 datasets still read and validate; webdataset reads ``motion.npy``.
The weights are random numbers (synthetic), matched by name by the test itself."""

import json
import os
import tarfile

import numpy as np
import pytest
import soundfile as sf
from kit import file_hashes

from fxh_cli.data import main as data_main
from fxh_data.dataset.manifest import MANIFEST, seal
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.dataset.validate import validate
from fxh_data.motion.channels import ARKIT52
from fxh_data.motion.representation import Representation, flame_channels
from fxh_data.prepare.pipeline import PrepareOptions, prepare

SOURCE_FPS, FPS = 50, 25  # the rows' rate; the dataset's: every second frame kept
ROWS = {"a": 30, "b": 34, "c": 28}  # sequence → source frames (50 fps)
AUDIO_S = {"a": 0.6, "b": 0.62, "c": 0.5}  # seconds: a and b as long as their frames, c shorter (cropped)
ARKIT_WEIGHTS = Representation.weights_of(ARKIT52, "arkit52", (0.0, 1.0))
OPTS = dict(corpus="table", fps=FPS, progress=False)


def _audio(folder: str, seq: str, seconds: float) -> str:
    name = f"{seq}.wav"
    rng = np.random.default_rng(len(seq))
    sf.write(os.path.join(folder, name), 0.1 * rng.standard_normal(int(seconds * 16000)), 16000)
    return name


def _weights(seq: str, frames: int) -> np.ndarray:
    """(T, 52) float32 weights in [0, 1], ARKit-52 in Live Link order (column i is ARKIT52[i])."""
    return np.random.default_rng(sum(map(ord, seq))).uniform(0, 1, (frames, 52)).astype(np.float32)


def _table(folder: str, rows: list[dict]) -> str:
    """LIST.csv with the columns of every row (cells a row lacks are empty)."""
    columns = ["subject", "sequence", "motion", "channels", "audio", "fps"]
    columns += sorted({c for r in rows for c in r} - set(columns))
    lines = [",".join(columns)] + [",".join(str(r.get(c, "")) for c in columns) for r in rows]
    path = os.path.join(folder, "LIST.csv")
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    return path


def build_arkit(folder: str) -> tuple[str, dict[str, np.ndarray]]:
    """Three rows of ARKit-52 weights: a (.npy, names in Live Link order, a text file), b (.npy,
    its columns reversed, the names a JSON list), c (.npz of one array per channel, shuffled, in
    Apple's lower camel case). Returns the table and each sample's expected motion (frames at
    25 fps, in Live Link order: the canonical order), computed here by name."""
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, "names.txt"), "w") as f:
        f.write("\n".join(ARKIT52) + "\n")
    with open(os.path.join(folder, "reversed.json"), "w") as f:
        json.dump(ARKIT52[::-1], f)
    rows, expected = [], {}
    for seq, t in ROWS.items():
        w = _weights(seq, t)
        row = {"subject": "S1", "sequence": seq, "audio": _audio(folder, seq, AUDIO_S[seq]), "fps": SOURCE_FPS}
        if seq == "a":
            np.save(os.path.join(folder, "a.npy"), w)
            row.update(motion="a.npy", channels="names.txt")
        elif seq == "b":
            np.save(os.path.join(folder, "b.npy"), w[:, ::-1])
            row.update(motion="b.npy", channels="reversed.json")
        else:
            order = np.random.default_rng(7).permutation(52)
            np.savez(os.path.join(folder, "c.npz"),
                     **{ARKIT52[i][0].lower() + ARKIT52[i][1:]: w[:, i] for i in order})
            row.update(motion="c.npz")
        rows.append(row)
        kept = w[::SOURCE_FPS // FPS]
        frames = min(len(kept), int(AUDIO_S[seq] * 16000) * FPS // 16000)
        expected[f"S1_S_{seq}"] = kept[:frames]
    return _table(folder, rows), expected


@pytest.fixture(scope="module")
def arkit(tmp_path_factory) -> tuple[str, dict[str, np.ndarray]]:
    root = tmp_path_factory.mktemp("arkit")
    table, expected = build_arkit(str(root / "corpus"))
    out = str(root / "ds")
    prepare([table], out, PrepareOptions(**OPTS))
    return out, expected


def test_an_arkit52_table_prepares_validates_and_reads_back_reordered_by_name(tmp_path, capsys):
    table, expected = build_arkit(str(tmp_path / "corpus"))
    out = str(tmp_path / "ds")
    assert data_main(["prepare", "--from", "table", table, "-o", out, "--fps", str(FPS), "--quiet"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"prepared {out}: 3 of 3 sequences written, 0 skipped; 1 shard(s)")
    assert "recipe none" in lines[0]
    assert lines[1:3] == [
        "  reordered S1_S_b: 52 of its 52 channels were in another order; matched by name into the dataset's "
        "[LIST.csv:3: motion b.npy]",
        f"  reordered S1_S_c: {sum(c != i for i, c in enumerate(_c_order()))} of its 52 channels were in another "
        "order; matched by name into the dataset's [LIST.csv:4: motion c.npz]"]
    report = validate(out)
    assert report.ok, report.errors
    ds = PreparedDataset(out)
    m = ds.manifest
    assert m.schema_version == 4 and m.motion == ARKIT_WEIGHTS and m.vertices == 0
    assert m.normalisation.recipe == "none" and m.normalisation.subjects == {}
    for key, want in expected.items():
        s = ds[key]
        assert s.vertices is None and s.motion.dtype == np.float32
        np.testing.assert_array_equal(s.motion, want)  # exact: float32 in, float32 out, matched by name
        assert s.template.shape == (52,) and not s.template.any()
        assert s.audio.shape == (len(want) * 640,)
    records = {r.key: r for r in m.samples}
    assert records["S1_S_a"].source_order is None
    assert records["S1_S_b"].source_order == tuple(range(51, -1, -1))
    assert records["S1_S_c"].source_order == _c_order()
    assert records["S1_S_c"].frames == 12 and records["S1_S_c"].scan_frames == 14  # cropped to the audio
    assert m.provenance.sequences["S1_S_b"] == {"motion": "LIST.csv:3: motion b.npy",
                                                "audio": "LIST.csv:3: audio b.wav"}


def _c_order() -> tuple[int, ...]:
    """Row c's source column of each ARKit-52 channel: the file holds channel order[j] in column j."""
    order = np.random.default_rng(7).permutation(52)
    return tuple(int(np.nonzero(order == i)[0][0]) for i in range(52))


def test_the_torch_dataset_serves_the_motion_where_it_serves_vertices(arkit):
    from fxh_data.dataset.torch_dataset import TorchDataset, pad_collate

    out, expected = arkit
    td = TorchDataset(out)
    item = td[td.keys.index("S1_S_b")]
    assert item["frames"] == 15 and tuple(item["vertices"].shape) == (15, 52)
    np.testing.assert_array_equal(item["vertices"].numpy(), expected["S1_S_b"])
    assert tuple(item["template"].shape) == (52,)
    batch = pad_collate([td[i] for i in range(len(td))])
    assert tuple(batch.vertices.shape) == (3, 15, 52) and tuple(batch.template.shape) == (3, 52)


def test_webdataset_reads_the_motion_members_and_their_channel_names(arkit):
    import webdataset as wds

    out, expected = arkit
    m = json.load(open(os.path.join(out, MANIFEST)))
    seen = set()
    urls = [os.path.join(out, sh["name"]) for sh in m["shards"]]
    for sample in wds.WebDataset(urls, shardshuffle=False, empty_check=False).decode():
        np.testing.assert_array_equal(sample["motion.npy"], expected[sample["__key__"]])
        assert sample["json"]["representation"] == m["representation"]
        assert sample["json"]["representation"]["channels"] == list(ARKIT52)
        seen.add(sample["__key__"])
    assert seen == set(expected)


def test_inspect_shows_the_representation_and_the_channel_order(arkit, capsys):
    out, _ = arkit
    assert data_main(["inspect", out]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("table dataset: 3 samples, 42 frames (0.0 min at 25 fps), 52 channels, recipe none, "
                               "float32, 1 shard(s), ")
    assert lines[1:3] == ["motion: weights: 52 channels of arkit52 in [0, 1]", "channels: in arkit52's canonical order"]
    assert data_main(["inspect", out, "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["motion"] == "weights: 52 channels of arkit52 in [0, 1]" and s["channel_order"] == []
    assert s["representation"] == ARKIT_WEIGHTS.to_json()


def _good_row(folder: str) -> dict:
    np.save(os.path.join(folder, "good.npy"), _weights("good", 20))
    with open(os.path.join(folder, "names.txt"), "w") as f:
        f.write("\n".join(ARKIT52) + "\n")
    return {"subject": "S1", "sequence": "good", "motion": "good.npy", "channels": "names.txt",
            "audio": _audio(folder, "good", 0.4), "fps": SOURCE_FPS}


def _names_file(folder: str, names) -> str:
    with open(os.path.join(folder, "bad_names.txt"), "w") as f:
        f.write("\n".join(names) + "\n")
    return "bad_names.txt"


def _misspelt(folder):
    return _weights("bad", 20), _names_file(folder, [n if n != "JawOpen" else "JawOpn" for n in ARKIT52])


def _missing(folder):
    return _weights("bad", 20)[:, :51], _names_file(folder, ARKIT52[:51])


def _repeated(folder):
    return _weights("bad", 20), _names_file(folder, ARKIT52[:51] + ("jawopen",))


def _narrow(folder):
    return _weights("bad", 20)[:, :51], _names_file(folder, ARKIT52)


def _non_finite(folder):
    w = _weights("bad", 20)
    w[3, ARKIT52.index("JawOpen")] = np.nan
    return w, _names_file(folder, ARKIT52)


def _beyond_float32(folder):
    w = _weights("bad", 20).astype(np.float64)
    w[5, ARKIT52.index("JawOpen")] = 1e39
    return w, _names_file(folder, ARKIT52)


def _out_of_range(folder):
    w = _weights("bad", 20)
    w[2, ARKIT52.index("MouthClose")] = 1.5
    w[7, ARKIT52.index("JawOpen")] = -0.25
    return w, _names_file(folder, ARKIT52)


BAD = {
    "a name not in the set": (_misspelt, "unreadable", "channel 'JawOpn' is not in the arkit52 set"),
    "a channel missing": (_missing, "unreadable", "channel 'TongueOut' of the arkit52 set is missing"),
    "a channel twice": (_repeated, "unreadable", "channel 'jawopen' is given twice (columns 18 and 52)"),
    "the wrong width": (_narrow, "unreadable", "motion has 51 columns but 52 channel names are given"),
    "a non-finite weight": (_non_finite, "non_finite", "channel 'JawOpen', frame 3: value nan is not finite"),
    "a weight beyond float32": (_beyond_float32, "non_finite",
                                "channel 'JawOpen', frame 5: value 1e+39 is beyond float32"),
    "a weight out of range": (_out_of_range, "out_of_range",
                              "channel 'MouthClose', frame 2: weight 1.5 is outside the declared range [0, 1]"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_a_bad_channel_or_value_costs_its_row_with_one_line_naming_the_file_and_the_channel(case, tmp_path):
    make, reason, message = BAD[case]
    folder = str(tmp_path / "corpus")
    os.makedirs(folder)
    good = _good_row(folder)
    weights, names = make(folder)
    np.save(os.path.join(folder, "bad.npy"), weights)
    bad = {**good, "sequence": "bad", "motion": "bad.npy", "channels": names, "audio": _audio(folder, "bad", 0.4)}
    out = str(tmp_path / "ds")
    m = prepare([_table(folder, [good, bad])], out, PrepareOptions(**OPTS)).manifest
    assert [s.key for s in m.samples] == ["S1_S_good"]
    assert [(s.key, s.reason, s.message, s.source) for s in m.skipped] == [
        ("S1_S_bad", reason, message, "LIST.csv:3: motion bad.npy")]
    assert validate(out).ok


def _mixed(folder: str, reverse: bool) -> str:
    """ARKit-52 rows and one row of a custom set of 3 weights (subject S0: its key sorts first, so
    its row decides nothing unless it is the first sample)."""
    good = _good_row(folder)
    np.save(os.path.join(folder, "custom.npy"), np.zeros((20, 3), np.float32))
    with open(os.path.join(folder, "custom.txt"), "w") as f:
        f.write("brow\njaw\nlid\n")
    custom = {**good, "subject": "S2", "sequence": "custom", "motion": "custom.npy", "channels": "custom.txt",
              "channel_set": "custom"}
    second = {**good, "subject": "S1", "sequence": "more"}
    rows = [good, second, custom]
    return _table(folder, rows[::-1] if reverse else rows)


def test_a_sample_of_another_representation_is_rejected_whatever_the_order_and_jobs(tmp_path):
    results = []
    for i, (reverse, jobs) in enumerate([(False, 1), (True, 2)]):
        folder = str(tmp_path / f"corpus{i}")
        os.makedirs(folder)
        out = str(tmp_path / f"ds{i}")
        m = prepare([_mixed(folder, reverse)], out, PrepareOptions(**OPTS, jobs=jobs)).manifest
        assert [s.key for s in m.samples] == ["S1_S_good", "S1_S_more"]
        results.append(([(s.key, s.reason, s.message) for s in m.skipped], file_hashes(out)))
    assert results[0][0] == [("S2_S_custom", "representation",
                              "its motion is weights: 3 channels of custom, the dataset's (its first sample's) is "
                              "weights: 52 channels of arkit52 in [0, 1]; a dataset has one representation")]
    assert results[0] == results[1]


def test_a_custom_set_takes_the_first_samples_order_and_reorders_the_others_by_name(tmp_path):
    folder = str(tmp_path / "corpus")
    os.makedirs(folder)
    rows = []
    for seq, names in (("a", ["brow", "jaw", "lid"]), ("b", ["LID", "brow", "jaw"])):
        np.save(os.path.join(folder, f"{seq}.npy"), np.arange(60, dtype=np.float32).reshape(20, 3) * (seq == "b"))
        with open(os.path.join(folder, f"{seq}.txt"), "w") as f:
            f.write("\n".join(names) + "\n")
        rows.append({"subject": "S1", "sequence": seq, "motion": f"{seq}.npy", "channels": f"{seq}.txt",
                     "channel_set": "custom", "audio": _audio(folder, seq, 0.4), "fps": SOURCE_FPS})
    out = str(tmp_path / "ds")
    m = prepare([_table(folder, rows)], out, PrepareOptions(**OPTS)).manifest
    assert m.motion == Representation.weights_of(("brow", "jaw", "lid"), "custom", None)
    assert [s.source_order for s in m.samples] == [None, (1, 2, 0)]
    source = np.arange(60, dtype=np.float32).reshape(20, 3)[::2]
    np.testing.assert_array_equal(PreparedDataset(out)["S1_S_b"].motion, source[:, [1, 2, 0]])
    assert validate(out).ok


def _rewrite_member(folder: str, key: str, member: str, change) -> None:
    """Replace a sample's shard member by ``change(bytes)`` (the same size), updating the
    manifest's checksums of the member and the shard, and resealing it: what only a check of
    the member's content can tell."""
    path = os.path.join(folder, MANIFEST)
    m = json.load(open(path))
    rec = next(s for s in m["samples"] if s["key"] == key)
    mem = rec["members"][member]
    shard = os.path.join(folder, rec["shard"])
    with open(shard, "r+b") as f:
        f.seek(mem["offset"])
        data = f.read(mem["size"])
        new = change(data)
        assert len(new) == len(data)
        f.seek(mem["offset"])
        f.write(new)
    import hashlib

    mem["sha256"] = hashlib.sha256(new).hexdigest()
    entry = next(sh for sh in m["shards"] if sh["name"] == rec["shard"])
    entry["sha256"] = hashlib.sha256(open(shard, "rb").read()).hexdigest()
    with open(path, "w") as f:
        json.dump(seal(m), f, indent=1, sort_keys=True)


def test_validate_refuses_a_metadata_member_whose_channel_order_differs_from_the_manifest(arkit, tmp_path):
    import shutil

    out = str(tmp_path / "ds")
    shutil.copytree(arkit[0], out)
    assert validate(out).ok

    def swapped(data: bytes) -> bytes:
        meta = json.loads(data)
        names = meta["representation"]["channels"]
        names[0], names[1] = names[1], names[0]
        return json.dumps(meta, sort_keys=True, separators=(",", ":")).encode()

    _rewrite_member(out, "S1_S_b", "json", swapped)
    assert validate(out).errors == [
        "shard-000000.tar: S1_S_b.json: channel 0 is 'EyeLookDownLeft', the manifest's channel 0 is 'EyeBlinkLeft' "
        "(its channel names or their order differ from the manifest's)"]


def test_validate_refuses_a_motion_member_outside_its_declared_range(arkit, tmp_path):
    import shutil

    out = str(tmp_path / "ds")
    shutil.copytree(arkit[0], out)
    m = json.load(open(os.path.join(out, MANIFEST)))
    rec = next(s for s in m["samples"] if s["key"] == "S1_S_a")
    header = rec["members"]["motion.npy"]["data_offset"] - rec["members"]["motion.npy"]["offset"]

    def raised(data: bytes) -> bytes:
        w = np.frombuffer(data[header:], "<f4").copy().reshape(15, 52)
        w[4, 17] = 2.0
        return data[:header] + w.tobytes()

    _rewrite_member(out, "S1_S_a", "motion.npy", raised)
    assert validate(out).errors == [
        "shard-000000.tar: S1_S_a.motion.npy: channel 'JawOpen', frame 4: weight 2.0 is outside the declared range "
        "[0, 1]"]


def test_a_vertex_dataset_records_its_topology_and_schema_3_datasets_still_validate(prepared_copy):
    m = json.load(open(os.path.join(prepared_copy, MANIFEST)))
    assert m["schema_version"] == 4
    assert m["representation"] == {"kind": "vertices", "topology": "biwi", "vertices": m["vertices"]}
    with tarfile.open(os.path.join(prepared_copy, m["shards"][0]["name"])) as tf:  # no representation in the member
        meta = json.loads(tf.extractfile(next(n for n in tf.getnames() if n.endswith(".json"))).read())
    assert "representation" not in meta
    del m["representation"]
    m["schema_version"] = 3
    with open(os.path.join(prepared_copy, MANIFEST), "w") as f:
        json.dump(seal(m), f, indent=1, sort_keys=True)
    report = validate(prepared_copy)
    assert report.ok, report.errors
    ds = PreparedDataset(prepared_copy)
    assert ds.manifest.representation is None
    assert ds.manifest.motion == Representation.vertices_of(m["vertices"], "unnamed")
    assert ds[0].motion is None and ds[0].vertices.shape[1:] == (m["vertices"], 3)


def test_a_schema_3_manifest_may_not_carry_a_representation(prepared_copy):
    m = json.load(open(os.path.join(prepared_copy, MANIFEST)))
    m["schema_version"] = 3
    with open(os.path.join(prepared_copy, MANIFEST), "w") as f:
        json.dump(seal(m), f, indent=1, sort_keys=True)
    assert validate(prepared_copy).errors == [f"manifest.json: schema: (top): False schema does not allow {{'kind': "
                                              f"'vertices', 'topology': 'biwi', 'vertices': {m['vertices']}}}"]


def test_flame_parameters_from_diffposetalk_npz_files(tmp_path, capsys):
    """exp (T, 50), pose (T, 6) and shape (T, 100) (the same every frame) per row: the motion is
    exp then pose, FLAME's channel names; each subject's shape is kept once in templates.npz; a row
    whose pose has the wrong width, or whose shape differs from its subject's, costs its row."""
    folder = str(tmp_path / "corpus")
    os.makedirs(folder)
    rng = np.random.default_rng(3)
    exp, pose = rng.normal(0, 1, (20, 50)).astype(np.float32), rng.normal(0, 0.1, (20, 6)).astype(np.float32)
    shapes = {"S1": rng.normal(0, 1, 100).astype(np.float32), "S2": rng.normal(0, 1, 100).astype(np.float32)}
    np.savez(os.path.join(folder, "a.npz"), exp=exp, pose=pose, shape=np.tile(shapes["S1"], (20, 1)))
    np.savez(os.path.join(folder, "b.npz"), exp=exp, pose=np.zeros((20, 9), np.float32), shape=shapes["S1"])
    np.savez(os.path.join(folder, "c.npz"), exp=exp, pose=pose, shape=shapes["S2"])  # not S1's shape
    np.savez(os.path.join(folder, "d.npz"), exp=exp, pose=pose, shape=shapes["S2"])
    rows = [{"subject": subject, "sequence": seq, "motion": f"{seq}.npz", "kind": "flame", "flame_version": "2023",
             "audio": _audio(folder, seq, 0.4), "fps": SOURCE_FPS}
            for subject, seq in (("S1", "a"), ("S1", "b"), ("S1", "c"), ("S2", "d"))]
    out = str(tmp_path / "ds")
    m = prepare([_table(folder, rows)], out, PrepareOptions(**OPTS)).manifest
    assert m.motion == Representation.flame("2023", 50, ("global", "jaw"), shape=100)
    assert m.motion.channels == flame_channels(50, ("global", "jaw"))
    assert [(s.key, s.reason, s.message) for s in m.skipped] == [
        ("S1_S_b", "unreadable", "array 'pose' (20, 9): pose global+jaw keeps 6 numbers per frame of the 20 frames "
         "of exp, expected (20, 6)"),
        ("S1_S_c", "representation", "its FLAME shape differs from that of S1's first sample S1_S_a; a subject has "
         "one shape")]
    ds = PreparedDataset(out)
    np.testing.assert_array_equal(ds["S1_S_a"].motion, np.concatenate([exp, pose], 1)[::2])
    for subject, shape in shapes.items():
        np.testing.assert_array_equal(ds.shape(subject), shape)
    assert validate(out).ok
    assert data_main(["inspect", out]) == 0
    assert capsys.readouterr().out.splitlines()[1:3] == [
        "motion: parameters: FLAME 2023, exp 50, pose global+jaw (56 numbers), shape 100",
        "channels: exp_000, exp_001, exp_002, exp_003, exp_004, exp_005, exp_006, exp_007 and 48 more"]
