"""The typed records between the stages and in the manifest (fxh_data.dataset.records): every record
survives a JSON round trip, a damaged record is refused in one line naming the field, and a
prepared dataset's manifest and metadata members parse into records that write the same bytes."""

from __future__ import annotations

import glob
import json
import os
import signal
import subprocess
import sys

import pytest
from conftest import corpus_archives
from hypothesis import given, settings
from hypothesis import strategies as st
from kit import file_hashes

from fxh_data.corpora import Identity, SequenceId
from fxh_data.dataset.manifest import MANIFEST, load_manifest, seal
from fxh_data.dataset.records import (
    CONTAINERS,
    Ignored,
    InputFile,
    Manifest,
    Member,
    PlannedSample,
    Rejected,
    SampleInfo,
    SampleMeta,
    SampleRecord,
    ShardEntry,
    Skipped,
    StagedAudio,
    StagedProblem,
    StagedScan,
    StagedTask,
    StagedTemplate,
    WrittenShard,
)
from fxh_data.dataset.shards import META
from fxh_data.dataset.validate import validate
from fxh_data.errors import DatasetError
from fxh_data.io.atomic import dumps_json
from fxh_data.prepare.align import SAMPLE_RATE, Alignment

ROUND_TRIP = settings(max_examples=60, deadline=None, derandomize=True, database=None)

text = st.text(max_size=8)
count = st.integers(0, 2**53)
number = st.floats(allow_nan=False, allow_infinity=False) | st.integers(-2**53, 2**53)
maybe_count = st.none() | count
identity = st.none() | st.builds(Identity, maybe_count, st.none() | text, maybe_count)
sequence = st.builds(SequenceId, text, text, identity)
rows = st.lists(count, max_size=5).map(tuple)
scan = st.builds(StagedScan, sequence, text, st.sampled_from(CONTAINERS), count, count, text, rows, text, count)
audio = st.builds(StagedAudio, sequence, text, count, text, text, count)
template = st.builds(StagedTemplate, text, text, count, count, text)
problem = st.builds(StagedProblem, text, text, text, text, text, text)
input_file = st.builds(InputFile, text, count, text)
member = (st.builds(Member, count, count, text)
          | st.builds(Member, count, count, text, count, text, st.lists(count, max_size=3).map(tuple)))
info_fields = dict(key=text, subject=text, sequence=text, sentence=maybe_count, emotion=count, intensity=maybe_count,
                   frames=count, audio_samples=count, audio_aligned=st.none() | st.tuples(count, count),
                   scan_frames=count, audio_samples_original=count, mismatch_s=number)
sample = st.builds(SampleRecord, **info_fields, shard=text, members=st.dictionaries(text, member, max_size=3))

RECORDS = {
    Rejected: st.builds(Rejected, text, text, text),
    Skipped: st.builds(Skipped, text, text, text, text, text, text),
    Ignored: st.builds(Ignored, text, count, st.lists(text, max_size=3).map(tuple)),
    InputFile: input_file,
    StagedProblem: problem,
    StagedScan: scan,
    StagedAudio: audio,
    StagedTemplate: template,
    StagedTask: st.builds(StagedTask, text, st.lists(input_file, max_size=2), st.lists(scan, max_size=2),
                          st.lists(audio, max_size=2), st.lists(template, max_size=2), st.lists(template, max_size=2),
                          st.lists(problem, max_size=2), st.lists(text, max_size=2), count, st.booleans()),
    PlannedSample: st.builds(PlannedSample, sequence, st.builds(Alignment, count, count, count, number, count),
                             scan, audio, count, count),
    Member: member,
    SampleInfo: st.builds(SampleInfo, **info_fields),
    SampleRecord: sample,
    SampleMeta: st.builds(SampleMeta, **info_fields, fps=count, sample_rate=count, recipe=text, vertex_encoding=text),
    ShardEntry: st.builds(ShardEntry, text, text, count, count),
    WrittenShard: st.builds(WrittenShard, text, text, count, st.lists(sample, max_size=2).map(tuple), text,
                            st.none() | number),
}


@pytest.mark.parametrize("kind", list(RECORDS), ids=lambda k: k.__name__)
@given(data=st.data())
@ROUND_TRIP
def test_every_record_survives_a_json_round_trip(kind, data):
    record = data.draw(RECORDS[kind])
    doc = record.to_json()
    back = kind.from_json(json.loads(json.dumps(doc, allow_nan=False)))
    assert back == record
    # SequenceId compares without its identity: the JSON says whether that survived too
    assert back.to_json() == doc


# One hand-made instance of each record: its JSON is damaged field by field below.
SEQ = SequenceId("M003", "angry_1_001", Identity(1, "angry", 3))
SCAN = StagedScan(SEQ, "vocaset.npy", "rows", 12, 5023, "/data/stack.npy", (3, 4, 5), "train", 60, 0)
AUDIO = StagedAudio(SEQ, "audio.pkl[M003]", 7680, "audio/M003.ab.npy", "train", 60)
INFO = dict(key="F1_41", subject="F1", sequence="e01", sentence=41, emotion=1, intensity=2, frames=10,
            audio_samples=6400, audio_aligned=(0, 6400), scan_frames=11, audio_samples_original=7000,
            mismatch_s=0.0375)
MEMBERS = {"vertices.npy": Member(512, 1328, "ab" * 32, 640, "<f4", (10, 20, 3)), "json": Member(2048, 90, "cd" * 32)}
SAMPLE = SampleRecord(**INFO, shard="shard-000000.tar", members=MEMBERS, first_frame=102)
EXAMPLES = [
    Rejected("a.tgz:x.wav", "unreadable", "not audio"),
    Skipped("F3_42", "F3", "e02", "missing_scan", "no scan for F3 e02", "faces03.tgz"),
    Ignored("corpus", 7, ("corpus/README", "corpus/notes.txt")),
    InputFile("faces01.tgz", 1234, "ef" * 32),
    StagedProblem("faces01.tgz:F1/e01.tgz", "frame 3 missing", "unreadable", "sequence", "F1", "e01"),
    SCAN,
    AUDIO,
    StagedTemplate("F1", "rigid_scans/F1.obj", 20, 36, "templates/F1.0a.npz"),
    StagedTask("0123456789abcdef0123", [InputFile("a.tgz", 3, "00" * 32)], [SCAN], [AUDIO], [], [], [], ["x"], 1,
               True),
    PlannedSample(SEQ, Alignment(10, 12, 7680, -0.01, 30), SCAN, AUDIO, 1, 2),
    MEMBERS["vertices.npy"],
    SampleInfo(**INFO),
    SAMPLE,
    SampleMeta(**INFO, fps=25, sample_rate=SAMPLE_RATE, recipe="faceXhubert", vertex_encoding="float32"),
    ShardEntry("shard-000000.tar", "12" * 32, 3072, 1),
    WrittenShard("shard-000000.tar", "12" * 32, 3072, (SAMPLE,), "34" * 32, 0.0004),
]
# Fields whose absence (or null) is a value: no intensity, no aligned span (schema 1), no array
# header (the json member), no float16 error (float32 vertices), no identity (a BIWI-style name),
# no first frame number (a whole-sequence array; datasets before it was recorded).
OPTIONAL = {"intensity", "audio_aligned", "data_offset", "float16_max_error", "identity", "first_frame"}


def _damaged(example) -> list[tuple[str, str, object]]:
    """(field, how, the damaged JSON) for every top-level field: removed, and of the wrong type."""
    doc = example.to_json()
    out = []
    for name, value in doc.items():
        if name not in OPTIONAL:
            out.append((name, "missing", {k: v for k, v in doc.items() if k != name}))
        wrong = 7 if isinstance(value, str) else True if isinstance(value, int) and not isinstance(value, bool) else "x"
        out.append((name, f"{wrong!r} for {value!r}"[:40], {**doc, name: wrong}))
    return out


CASES = [(type(e), name, how, doc) for e in EXAMPLES for name, how, doc in _damaged(e)]


@pytest.mark.parametrize("kind, name, how, doc", CASES,
                         ids=[f"{k.__name__}.{n}:{h.split()[0]}" for k, n, h, _ in CASES])
def test_a_damaged_record_is_one_line_naming_the_field(kind, name, how, doc):
    with pytest.raises(DatasetError) as exc:
        kind.from_json(doc, "rec")
    message = str(exc.value)
    assert "\n" not in message and message.startswith("rec")
    assert f"'{name}'" in message or f".{name}" in message, message


def test_damage_inside_a_nested_record_names_its_path():
    doc = SAMPLE.to_json()
    doc["members"]["json"]["sha256"] = None
    with pytest.raises(DatasetError, match=r"^samples\[4\]\.members\.json: field 'sha256' is null, expected a string$"):
        SampleRecord.from_json(doc, "samples[4]")
    task = EXAMPLES[8].to_json()
    task["scans"][0]["rows"] = [1, "2"]
    with pytest.raises(DatasetError, match=r"^marker\.scans\[0\]: field 'rows' is an array, expected an array of "):
        StagedTask.from_json(task, "marker")
    with pytest.raises(DatasetError, match=r"^marker: an array, expected an object$"):
        StagedTask.from_json([task], "marker")
    scan = {**SCAN.to_json(), "container": "zip"}
    with pytest.raises(DatasetError, match=r"field 'container' is 'zip', expected one of tar, tgz, frames"):
        StagedScan.from_json(scan)


def test_a_prepared_manifest_parses_into_records_that_write_the_same_bytes(prepared):
    with open(os.path.join(prepared, MANIFEST), "rb") as f:
        raw = f.read()
    m = json.loads(raw)
    manifest = load_manifest(prepared)
    samples = manifest.samples
    assert [s.key for s in samples] == [s["key"] for s in m["samples"]] and len(samples) == m["counts"]["written"]
    assert m["skipped"]  # BIWI's gaps: the report is not empty
    assert dumps_json(manifest.to_json()) == raw
    assert Manifest.from_json(json.loads(raw)) == manifest and manifest.folder == prepared
    # each sample's metadata member is the SampleMeta of its manifest record, byte for byte
    for s in samples:
        meta = s.members[META]
        with open(os.path.join(prepared, s.shard), "rb") as f:
            f.seek(meta.offset)
            stored = f.read(meta.size)
        expected = SampleMeta(**s.shared(), fps=manifest.fps, sample_rate=SAMPLE_RATE,
                              recipe=manifest.normalisation.recipe, vertex_encoding=manifest.vertex_encoding)
        assert SampleMeta.from_json(json.loads(stored)) == expected
        assert json.dumps(expected.to_json(), sort_keys=True, separators=(",", ":")).encode() == stored


def test_validate_reports_a_sample_field_the_schema_admits_but_the_record_does_not(prepared_copy):
    # JSON Schema's "integer" admits 10.0; a record holds an int, and validate says which field
    path = os.path.join(prepared_copy, MANIFEST)
    m = json.load(open(path))
    m["samples"][1]["frames"] = float(m["samples"][1]["frames"])
    with open(path, "wb") as f:
        f.write(dumps_json(seal(m)))
    assert validate(prepared_copy).errors == [
        f"{MANIFEST}: samples[1]: field 'frames' is a number, expected an integer"]


def test_a_damaged_work_record_is_redone_not_trusted(tiny_corpus, prepared, tmp_path):
    """A killed run's markers and shard records are read back through the records: one that does
    not parse (another fxh version's, or damaged) is redone, and the dataset is the same bytes."""
    out = str(tmp_path / "ds")
    cmd = [sys.executable, "-m", "fxh_cli.data", "prepare", *corpus_archives(tiny_corpus), "-o", out, "--jobs", "1",
           "--quiet", "--shard-mb", "3"]
    killed = subprocess.run(cmd, capture_output=True, start_new_session=True, timeout=120,
                            env={**os.environ, "FXH_CRASH_AT": "shard:1"})
    assert killed.returncode == -signal.SIGKILL
    markers = sorted(glob.glob(os.path.join(out, ".fxh-work", "tasks", "*.json")))
    shard_records = glob.glob(os.path.join(out, ".fxh-work", "shards", "*.json"))
    assert len(markers) == len(corpus_archives(tiny_corpus)) and len(shard_records) == 1
    docs = {p: json.load(open(p)) for p in markers + shard_records}
    with_audio = next(p for p in markers if docs[p]["audio"])
    with_scans = [p for p in markers if docs[p]["scans"]]
    damaged = {with_audio: {**docs[with_audio], "audio": [{**docs[with_audio]["audio"][0], "samples": "7680"}]},
               with_scans[0]: {k: v for k, v in docs[with_scans[0]].items() if k != "scans"},
               shard_records[0]: {**docs[shard_records[0]],
                                  "samples": [{**docs[shard_records[0]]["samples"][0], "members": None}]}}
    for path, doc in damaged.items():
        with open(path, "w") as f:
            json.dump(doc, f)
    with open(with_scans[1], "w") as f:
        f.write('{"task": ')  # cut short
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert file_hashes(out) == file_hashes(prepared)


def test_a_damaged_manifest_is_one_line_naming_the_field(prepared):
    with open(os.path.join(prepared, MANIFEST), "rb") as f:
        doc = json.load(f)
    cases = [({**doc, "fps": "25"}, "manifest: field 'fps' is a string, expected an integer"),
             ({k: v for k, v in doc.items() if k != "counts"}, "manifest: field 'counts' is missing"),
             ({**doc, "colour": "red"}, "manifest: unknown field 'colour'"),
             ({**doc, "counts": {**doc["counts"], "kept": 1}}, "manifest.counts: unknown field 'kept'"),
             ({**doc, "samples": [*doc["samples"][:2], {**doc["samples"][2], "frames": None}]},
              "manifest.samples[2]: field 'frames' is null, expected an integer"),
             ({**doc, "splits": {"faceXhubert": {"train": [1]}}},
              "manifest.splits.faceXhubert: field 'train' is an array, expected an array of strings"),
             ({**doc, "regions": {"folder": "r", "indexing": "all", "lve": {}, "fdd": {}}},
              "manifest.regions: field 'indexing' is 'all', expected one of full, subset")]
    for damaged, message in cases:
        with pytest.raises(DatasetError) as exc:
            Manifest.from_json(damaged)
        assert str(exc.value) == message


def test_an_unknown_field_of_any_record_is_named():
    for example in EXAMPLES:
        with pytest.raises(DatasetError) as exc:
            type(example).from_json({**example.to_json(), "extra": 1}, "rec")
        assert str(exc.value) == "rec: unknown field 'extra'"
