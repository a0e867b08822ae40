"""FLAME (fxh_data/motion/flame.py): the model file read without chumpy, decoding equal to the
``smplx`` package's own FLAME layer, fitting parameters back from vertices, hostile model files.

The FLAME model is licence-gated: every model here is SYNTHETIC — random bases of FLAME's real
shapes and a valid kinematic tree (``synthetic_flame``, what ``fxh-data synth --layout flame-model``
writes), written in the real files' structures:

- 2023 style (``flame2023.pkl``): a pickle of numpy arrays, ``J_regressor`` a scipy ``csc_matrix``
  as today's scipy pickles it (module ``scipy.sparse._csc``): ``flame_pickle``.
- 2020 style (``generic_model.pkl``, written under Python 2 by chumpy-era code): arrays held in
  chumpy ``Ch`` objects and a ``J_regressor`` pickled by a scipy of that era (module
  ``scipy.sparse.csc``), without chumpy installed. ``_Ch`` below pickles as chumpy's ``Ch`` does:
  chumpy/ch.py defines no ``__reduce__`` and a ``__getstate__`` returning its ``__dict__`` less
  ``_parents`` and ``_cache``: for a ``Ch(array)`` as ``Ch.__new__`` makes it, ``_dirty_vars``
  ({'x'}), ``_itr``, ``_make_dense``, ``_make_sparse``, ``_depends_on_deps`` and the array ``x``
  (github:mattloper/chumpy ``chumpy/ch.py``). Checked once against chumpy 0.70 from PyPI
  (imported from its unpacked sdist, numpy's removed aliases put back): its pickle of
  ``{'shapedirs': Ch(array)}`` and ``_Ch``'s are byte-identical under protocols 0 and 2 —
  protocol 2 is GLOBAL 'chumpy.ch Ch', EMPTY_TUPLE, NEWOBJ, the state dict, BUILD; protocol 0
  ``copy_reg._reconstructor(Ch, object, None)`` then BUILD.
"""

from __future__ import annotations

import os
import pickle
import sys
import types

import numpy as np
import pytest
import scipy.sparse

from fxh_data.errors import InputError, UsageError
from fxh_data.io.safe_pickle import load_restricted
from fxh_data.motion.flame import FLAME_VERTICES, fit_flame, load_flame
from fxh_data.motion.representation import FLAME_JOINTS, Representation
from fxh_data.prepare.synth_motion import FLAME_FACES, FLAME_PARENTS, FLAME_ROOT, flame_pickle, synthetic_flame


class _Ch:
    """Pickles exactly as chumpy's ``Ch`` (module docstring)."""

    def __init__(self, x):
        self.x = np.asarray(x, np.float64)

    def __getstate__(self):
        return {"_dirty_vars": {"x"}, "_itr": None, "_make_dense": False, "_make_sparse": False,
                "_depends_on_deps": {}, "x": self.x}


class _OldCsc:
    """Pickles as a csc_matrix of the scipy of FLAME 2020's time (module scipy.sparse.csc)."""

    def __init__(self, m):
        self.__dict__.update(_shape=m.shape, maxprint=50, indptr=m.indptr, indices=m.indices, data=m.data)


def write_2020(model: dict, path, monkeypatch, protocol: int = 2) -> None:
    """The model with its arrays in chumpy ``Ch`` objects and an old scipy's csc_matrix."""
    chumpy, ch, csc = types.ModuleType("chumpy"), types.ModuleType("chumpy.ch"), types.ModuleType("scipy.sparse.csc")
    _Ch.__module__, _Ch.__qualname__, ch.Ch = "chumpy.ch", "Ch", _Ch
    _OldCsc.__module__, _OldCsc.__qualname__, csc.csc_matrix = "scipy.sparse.csc", "csc_matrix", _OldCsc
    with monkeypatch.context() as m:
        for name, module in (("chumpy", chumpy), ("chumpy.ch", ch), ("scipy.sparse.csc", csc)):
            m.setitem(sys.modules, name, module)
        held = {k: _Ch(v) if k in ("v_template", "shapedirs", "posedirs", "weights") else v for k, v in model.items()}
        held["J_regressor"] = _OldCsc(scipy.sparse.csc_matrix(model["J_regressor"]))
        with open(path, "wb") as f:
            pickle.dump(held, f, protocol=protocol)


@pytest.fixture(scope="module")
def model_files(tmp_path_factory):
    """(the synthetic model's arrays, its 2023-style file in a folder as smplx's FLAME layer wants it)."""
    folder = tmp_path_factory.mktemp("flame")
    model = synthetic_flame()
    (folder / "FLAME_NEUTRAL.pkl").write_bytes(flame_pickle(model))
    rng = np.random.default_rng(5)  # smplx's FLAME also reads landmark embeddings (synthetic too)
    with open(folder / "flame_static_embedding.pkl", "wb") as f:
        pickle.dump({"lmk_face_idx": rng.integers(0, FLAME_FACES, 51), "lmk_b_coords": rng.dirichlet(np.ones(3), 51)},
                    f)
    return model, folder


def random_params(representation: Representation, frames: int, seed: int, angle: float = 0.3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    exp = rng.normal(0, 1.0, (frames, representation.exp))
    pose = rng.uniform(-angle, angle, (frames, 3 * len(representation.pose_joints)))
    return np.concatenate([exp, pose], axis=1)


def smplx_vertices(folder, params: np.ndarray, representation: Representation, shape) -> np.ndarray:
    """The same parameters through ``smplx.FLAME`` (float64)."""
    torch = pytest.importorskip("torch")
    smplx = pytest.importorskip("smplx")
    frames = len(params)
    layer = smplx.FLAME(model_path=str(folder), num_betas=max(len(shape), 1),
                        num_expression_coeffs=representation.exp, batch_size=frames, dtype=torch.float64)
    pose = {j: np.zeros((frames, 3)) for j in FLAME_JOINTS}
    for i, j in enumerate(representation.pose_joints):
        pose[j] = params[:, representation.exp + 3 * i:representation.exp + 3 * i + 3]
    t = lambda a: torch.tensor(np.asarray(a), dtype=torch.float64)  # noqa: E731
    betas = np.zeros((frames, max(len(shape), 1)))
    betas[:, :len(shape)] = shape
    with torch.no_grad():
        out = layer(betas=t(betas), expression=t(params[:, :representation.exp]), global_orient=t(pose["global"]),
                    neck_pose=t(pose["neck"]), jaw_pose=t(pose["jaw"]), leye_pose=t(pose["eye_left"]),
                    reye_pose=t(pose["eye_right"]), transl=t(np.zeros((frames, 3))))
    return out.vertices.numpy()


# --- decoding equals smplx's FLAME layer ---------------------------------------------------------
@pytest.mark.parametrize("exp, joints, shape", [(100, FLAME_JOINTS, 300), (50, ("global", "jaw"), 20),
                                                (10, (), 0)])
def test_decode_equals_smplx_flame(model_files, exp, joints, shape):
    model, folder = model_files
    representation = Representation.flame("2023", exp, joints, shape)
    params = random_params(representation, 5, seed=exp)
    betas = np.random.default_rng(1).normal(0, 1.0, shape)
    flame = load_flame(str(folder / "FLAME_NEUTRAL.pkl"))
    got = flame.decode(params, representation, betas if shape else None)
    want = smplx_vertices(folder, params, representation, betas)
    assert got.shape == (5, FLAME_VERTICES, 3) and got.dtype == np.float64
    assert np.abs(got - want).max() < 1e-6
    assert np.abs(got - flame.v_template).max() > 1e-3  # the parameters did move the mesh


def test_the_2020_chumpy_file_loads_to_the_same_arrays(model_files, tmp_path, monkeypatch):
    model, folder = model_files
    new = load_flame(str(folder / "FLAME_NEUTRAL.pkl"))
    assert "chumpy" not in sys.modules
    for protocol in (0, 2):
        write_2020(model, tmp_path / "generic_model.pkl", monkeypatch, protocol)
        old = load_flame(str(tmp_path / "generic_model.pkl"))
        assert old.chumpy and not new.chumpy and old.source == "generic_model.pkl"
        for name in ("v_template", "shapedirs", "posedirs", "j_regressor", "weights", "faces"):
            np.testing.assert_array_equal(getattr(old, name), getattr(new, name))
        np.testing.assert_array_equal(old.j_regressor, model["J_regressor"])
        np.testing.assert_array_equal(old.shapedirs, model["shapedirs"])
        assert old.parents == new.parents == FLAME_PARENTS
    assert "chumpy" not in sys.modules


def test_decode_refuses_parameters_of_another_width(model_files):
    flame = load_flame(str(model_files[1] / "FLAME_NEUTRAL.pkl"))
    representation = Representation.flame("2023", 100)
    with pytest.raises(UsageError) as e:
        flame.decode(np.zeros((3, 100)), representation)
    assert str(e.value) == ("FLAME parameters of shape [3, 100]: expected (frames, 106) for parameters: FLAME 2023, "
                            "exp 100, pose global+jaw (106 numbers), shape 0")


# --- hostile model files -------------------------------------------------------------------------
class _Payload:
    def __reduce__(self):
        return (os.system, ("touch /tmp/fxh-flame-pwned",))


def _refused(path, content) -> str:
    with open(path, "wb") as f:
        f.write(content if isinstance(content, bytes) else pickle.dumps(content, protocol=2))
    with pytest.raises(InputError) as e:
        load_flame(str(path))
    assert "\n" not in str(e.value)
    return str(e.value)


def test_hostile_model_files(model_files, tmp_path):
    model = dict(model_files[0], shapedirs=model_files[0]["shapedirs"].astype(np.float16))  # (quicker to write)
    path = tmp_path / "generic_model.pkl"
    assert _refused(path, dict(model, weights=_Payload())) == ("generic_model.pkl: not a model pickle of arrays "
                                                               "(refused global posix.system)")
    assert not os.path.exists("/tmp/fxh-flame-pwned")
    assert _refused(path, dict(model, shapedirs=model["shapedirs"][:, :, :300])) == (
        "generic_model.pkl: array 'shapedirs' of shape [5023, 3, 300]: expected [5023, 3, 400]")
    assert _refused(path, {k: v for k, v in model.items() if k != "posedirs"}) == (
        "generic_model.pkl: no array 'posedirs': not a FLAME model")
    assert _refused(path, [model["v_template"]]) == ("generic_model.pkl: a pickle of list, not a FLAME model's "
                                                     "dict of arrays")
    huge = scipy.sparse.csc_matrix(model["J_regressor"])
    huge._shape = (10 ** 9, 10 ** 9)  # a few bytes claiming 10^18 entries
    assert _refused(path, dict(model, J_regressor=huge)) == (
        "generic_model.pkl: array 'J_regressor' of shape [1000000000, 1000000000]: expected [5, 5023]")
    forged = scipy.sparse.csc_matrix(model["J_regressor"])
    forged.indices = forged.indices + FLAME_VERTICES  # rows past the shape
    assert _refused(path, dict(model, J_regressor=forged)) == (
        "generic_model.pkl: array 'J_regressor': a sparse matrix whose indices do not fit its shape [5, 5023]")
    assert _refused(path, dict(model, kintree_table=np.array([[FLAME_ROOT, 2, 1, 1, 1], [0, 1, 2, 3, 4]]))) == (
        "generic_model.pkl: array 'kintree_table': parents [2, 1, 1, 1] of joints 1… are no kinematic tree "
        "(each joint's parent comes before it)")
    bad = model["weights"].copy()
    bad[7, 1] = np.nan
    assert _refused(path, dict(model, weights=bad)) == "generic_model.pkl: array 'weights': not all finite numbers"
    assert _refused(path, dict(model, f=np.array([[0, 1, FLAME_VERTICES]]))) == (
        "generic_model.pkl: array 'f' of shape [1, 3] (int64): expected (faces, 3) vertex indices below 5023")
    assert _refused(path, dict(model, v_template="5023 x 3")) == (
        "generic_model.pkl: 'v_template' is str, not an array of numbers")
    assert _refused(path, dict(model, posedirs=np.array([1.0, None], dtype=object))) == (  # objects, not numbers
        "generic_model.pkl: 'posedirs' is an array of object, not an array of numbers")
    # an array whose header claims 10^9 float64s (8 GB) over 8 bytes: refused from the bytes, nothing allocated
    claim = pickle.dumps({"v_template": np.zeros(1)}, protocol=2)
    claim = claim.replace(b"K\x01\x85", b"\x8a\x05" + (10 ** 9).to_bytes(5, "little") + b"\x85", 1)
    assert _refused(path, claim) == ("generic_model.pkl: not a model pickle of arrays (buffer size does not match "
                                     "array size)")
    whole = pickle.dumps(model, protocol=2)
    assert _refused(path, whole[:len(whole) // 2]).startswith("generic_model.pkl: not a model pickle of arrays (")
    # the stand-ins admit only what chumpy and scipy pickle: no other class through copy_reg._reconstructor
    evil = (b"\x80\x02}q\x00X\x01\x00\x00\x00aq\x01ccopy_reg\n_reconstructor\nq\x02cnumpy\nndarray\nq\x03"
            b"c__builtin__\nobject\nq\x04N\x87q\x05Rq\x06s.")
    assert _refused(path, evil) == ("generic_model.pkl: not a model pickle of arrays (refused "
                                    "copy_reg._reconstructor of anything but chumpy or scipy arrays)")
    no_x = b"\x80\x02}q\x00X\x01\x00\x00\x00aq\x01cchumpy.ch\nCh\nq\x02)\x81q\x03}q\x04bs."
    assert _refused(path, no_x) == ("generic_model.pkl: not a model pickle of arrays (a chumpy Ch whose state holds "
                                    "no array 'x')")
    with pytest.raises(InputError) as e:  # the plain-data unpickler (templates.pkl) still refuses chumpy
        load_restricted(no_x, "templates.pkl")
    assert str(e.value) == "templates.pkl: not a plain-data pickle (refused global chumpy.ch.Ch)"
    os.mkfifo(tmp_path / "fifo.pkl")
    with pytest.raises(InputError) as e:
        load_flame(str(tmp_path / "fifo.pkl"))
    assert str(e.value) == "fifo.pkl: fifo, not read"


# --- fitting -------------------------------------------------------------------------------------
@pytest.mark.parametrize("exp, joints", [(100, ("global", "jaw")), (50, FLAME_JOINTS)])
def test_fit_recovers_the_parameters(model_files, exp, joints):
    flame = load_flame(str(model_files[1] / "FLAME_NEUTRAL.pkl"))
    representation = Representation.flame("2023", exp, joints, 20)
    params = random_params(representation, 6, seed=3)
    shape = np.random.default_rng(2).normal(0, 1.0, 20)
    vertices = flame.decode(params, representation, shape)
    fit = fit_flame(flame, vertices, representation, shape)
    assert fit.params.shape == params.shape and fit.params.dtype == np.float32
    assert np.abs(fit.params - params).max() < 1e-5
    again = flame.decode(fit.params, representation, shape)
    rms = np.sqrt(((again - vertices) ** 2).sum(axis=2).mean(axis=1))
    np.testing.assert_allclose(fit.residual, rms, rtol=1e-12, atol=0)
    assert fit.residual.max() < 1e-6


def test_fit_reports_the_residual_of_noisy_vertices(model_files):
    flame = load_flame(str(model_files[1] / "FLAME_NEUTRAL.pkl"))
    representation = Representation.flame("2023", 20)
    params = random_params(representation, 4, seed=4)
    vertices = flame.decode(params, representation)
    noisy = vertices + np.random.default_rng(9).normal(0, 1e-3, vertices.shape)
    noisy[2] += np.random.default_rng(10).normal(0, 5e-3, vertices.shape[1:])  # well above the median: a second start
    fit = fit_flame(flame, noisy, representation)
    again = flame.decode(fit.params, representation)
    rms = np.sqrt(((again - noisy) ** 2).sum(axis=2).mean(axis=1))
    np.testing.assert_allclose(fit.residual, rms, rtol=1e-12, atol=0)
    assert np.all(fit.residual < np.sqrt(((vertices - noisy) ** 2).sum(axis=2).mean(axis=1)))  # fits at least as well
    assert np.abs(fit.params[[0, 1, 3]] - params[[0, 1, 3]]).max() < 0.05


def test_fit_without_pose_and_without_frames(model_files):
    flame = load_flame(str(model_files[1] / "FLAME_NEUTRAL.pkl"))
    representation = Representation.flame("2023", 3, ())
    params = random_params(representation, 2, seed=6)
    fit = fit_flame(flame, flame.decode(params, representation), representation)
    assert np.abs(fit.params - params).max() < 1e-5
    empty = fit_flame(flame, np.zeros((0, FLAME_VERTICES, 3)), representation)
    assert empty.params.shape == (0, 3) and empty.residual.shape == (0,)
    with pytest.raises(UsageError) as e:
        fit_flame(flame, np.zeros((2, 100, 3)), representation)
    assert str(e.value) == "FLAME fits (frames, 5023, 3) finite vertices, not [2, 100, 3]"
