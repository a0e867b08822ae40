"""General sample identity: schema 3 (free sequence names, emotion vocabulary, intensities) beside
the datasets and checkpoints of schema 2, which still read, validate and load."""

import json
import os

import pytest

from fxh_data.corpora import BIWI_EMOTIONS, Identity, SequenceId
from fxh_data.dataset.manifest import MANIFEST, schema_errors, seal
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.dataset.validate import validate


def _as_schema_2(folder: str) -> None:
    """What fxh wrote before schema 3: the same shards, the manifest without the emotion
    vocabulary and intensities (and the representation of schema 4), schema_version 2."""
    path = os.path.join(folder, MANIFEST)
    m = json.load(open(path))
    del m["emotions"], m["intensities"], m["representation"]
    m["schema_version"] = 2
    with open(path, "w") as f:
        json.dump(seal(m), f)


def test_biwi_datasets_list_facexhuberts_two_emotions(prepared):
    ds = PreparedDataset(prepared)
    assert ds.manifest.schema_version == 4
    assert ds.emotions == ["neutral", "expressive"] and ds.intensities == []
    by_key = {s.key: s.to_json() for s in ds.manifest.samples}
    assert by_key["F1_01"]["emotion"] == 0 and by_key["F1_41"]["emotion"] == 1
    assert by_key["F1_41"]["sequence"] == "e01" and by_key["F1_41"]["sentence"] == 41
    assert "intensity" not in by_key["F1_41"] and ds["F1_41"].intensity is None


def test_a_schema_2_dataset_still_reads_and_validates(prepared_copy):
    _as_schema_2(prepared_copy)
    assert validate(prepared_copy).ok, validate(prepared_copy).errors
    ds = PreparedDataset(prepared_copy)
    assert ds.emotions == list(BIWI_EMOTIONS) and ds.intensities == []
    assert ds["F1_41"].emotion == 1 and ds["F1_41"].sentence == 41


@pytest.mark.parametrize("edit, needle", [
    (lambda m: m.pop("emotions"), "'emotions' is a required property"),
    (lambda m: m.update(schema_version=2), "does not allow ['neutral', 'expressive']"),  # schema 2 has no vocabulary
    (lambda m: m["samples"][0].update(emotion=-1), "less than the minimum"),
])
def test_the_schema_ties_the_vocabulary_to_version_3(prepared, edit, needle):
    m = json.load(open(os.path.join(prepared, MANIFEST)))
    edit(m)
    assert any(needle in e for e in schema_errors(m)), schema_errors(m)


def test_schema_2_keeps_biwi_shaped_identity(prepared):
    m = json.load(open(os.path.join(prepared, MANIFEST)))
    del m["emotions"], m["intensities"], m["representation"]
    m["schema_version"] = 2
    assert schema_errors(m) == []
    m["samples"][0]["sequence"] = "angry_001"
    assert any("does not match" in e for e in schema_errors(m))


def test_an_emotion_index_outside_the_vocabulary_is_found(prepared_copy):
    path = os.path.join(prepared_copy, MANIFEST)
    m = json.load(open(path))
    m["samples"][0]["emotion"] = 2
    with open(path, "w") as f:
        json.dump(seal(m), f)
    errors = validate(prepared_copy).errors
    assert any("emotion 2 is not an index into the 2 emotions" in e for e in errors), errors


@pytest.mark.parametrize("seq, key, sentence, emotion", [
    (SequenceId("F1", "e01"), "F1_41", 41, "expressive"),
    (SequenceId("F1", "07"), "F1_07", 7, "neutral"),
    (SequenceId("M003", "angry_2_001", Identity(None, "angry", 2)), "M003_S_angry_2_001", None, "angry"),
    (SequenceId("M003", "take3", Identity(12, None, None)), "M003_S_take3", 12, "neutral"),
])
def test_sequence_ids_name_keys_and_identity(seq, key, sentence, emotion):
    assert (seq.key, seq.sentence, seq.emotion) == (key, sentence, emotion)


def test_a_config_written_before_emotions_builds_biwis_conditioning():
    torch = pytest.importorskip("torch")
    pytest.importorskip("transformers")
    from fxh_model.network.facexhubert import FaceXHuBERT, ModelConfig, emotion_input

    old = {"n_vertices": 40, "subjects": ["A", "B"], "encoder": "tiny"}  # a schema-2 run's config
    model = FaceXHuBERT(ModelConfig(**old), pretrained=False)
    assert model.emo_vector.weight.shape == (256, 2)
    assert torch.equal(emotion_input(model.cfg.emotions, model.cfg.intensities, 1, None), torch.tensor([[0.0, 1.0]]))
    mead = FaceXHuBERT(ModelConfig(**old, emotions=["angry", "happy", "neutral"], intensities=[1, 2, 3]),
                       pretrained=False)
    assert mead.emo_vector.weight.shape == (256, 6)
    assert torch.equal(emotion_input(mead.cfg.emotions, mead.cfg.intensities, 1, 3),
                       torch.tensor([[0.0, 1.0, 0.0, 0.0, 0.0, 1.0]]))
