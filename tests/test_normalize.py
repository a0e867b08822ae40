import numpy as np
import pytest
import trimesh

from fxh_data.assets import biwi_topology
from fxh_data.errors import InputError
from fxh_data.prepare.normalize import denormalise, frame_stats, normalise, subject_stats


@pytest.fixture(scope="module")
def face():
    topo, faces = biwi_topology()
    rng = np.random.default_rng(3)
    template = topo * np.array([1, -1, -1]) * [185.0, 201.0, 176.0] + [12.0, -30.0, 650.0]
    frames = (template[None] + rng.normal(0, 1.5, (4,) + template.shape)).astype(np.float32)
    return template, faces, frames


def test_faceXhubert_is_the_formula_bit_exact(face):
    template, faces, frames = face
    st = subject_stats(template, faces, "faceXhubert", "T.obj")
    out = normalise(frames, st)
    expected = np.empty(frames.shape, np.float64)
    for a in range(3):  # per axis, as vertex_process.py does
        col = template[:, a].astype(np.float64)
        expected[..., a] = (frames[..., a].astype(np.float64) - col.mean()) / (col.max() - col.min())
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, expected.astype(np.float32))


def test_isotropic_uses_one_scale(face):
    template, faces, frames = face
    st = subject_stats(template, faces, "isotropic", "T.obj")
    s = max(np.ptp(template[:, a]) for a in range(3))
    np.testing.assert_array_equal(normalise(frames, st),
                                  ((frames.astype(np.float64) - template.mean(0)) / s).astype(np.float32))


def test_codetalker_rotates_centres_and_scales_each_frame_to_unit_area(face):
    template, faces, frames = face
    st = subject_stats(template, faces, "codetalker", "T.obj")
    fs = frame_stats(frames, faces)
    out = normalise(frames, st, fs)
    for t in range(len(frames)):
        rotated = frames[t].astype(np.float64) @ np.diag([1.0, -1.0, -1.0])
        area = trimesh.Trimesh(rotated, faces, process=False).area  # an independent area
        expected = (rotated - rotated.mean(0)) / np.sqrt(area)
        np.testing.assert_allclose(out[t], expected, rtol=0, atol=1e-6)
        assert trimesh.Trimesh(out[t].astype(np.float64), faces, process=False).area == pytest.approx(1.0, rel=1e-5)


@pytest.mark.parametrize("recipe", ["faceXhubert", "isotropic", "codetalker"])
def test_inverse_returns_raw_within_1e6_relative(face, recipe):
    template, faces, frames = face
    st = subject_stats(template, faces, recipe, "T.obj")
    fs = frame_stats(frames, faces) if recipe == "codetalker" else None
    back = denormalise(normalise(frames, st, fs), st, fs)
    # relative to the data's magnitude (an element-wise ratio is meaningless where a coordinate is ~0)
    assert np.abs(back - frames).max() <= 1e-6 * np.abs(frames).max()
    # a prediction (no per-frame stats) maps back through the template's statistics
    assert np.abs(denormalise(normalise(template, st), st) - template).max() <= 1e-6 * np.abs(template).max()


def test_degenerate_template_is_an_input_error(face):
    template, faces, _ = face
    flat = template.copy()
    flat[:, 2] = 5.0
    with pytest.raises(InputError) as e:
        subject_stats(flat, faces, "faceXhubert", "rigid_scans/F1.obj")
    assert e.value.reason == "degenerate_template" and "rigid_scans/F1.obj" in str(e.value)
