"""Weight fits (fxh_data.motion.fit): exact recovery of weights a synthetic rig generated (bounds
included), the residual as the RMS of (fitted decode − input) computed here, and the optimum
against scipy's bounded least squares on the same objective written out in full."""

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from fxh_data.errors import InputError, UsageError
from fxh_data.motion.fit import fit_weights
from fxh_data.motion.rig import load_rig


def synthetic_rig(tmp_path, c=12, v=400, seed=0, correlated=True):
    """A synthetic Audio2Face-3D-style .npz rig (metres): a random neutral, deltas of a few mm that
    overlap (each a mix of the others plus its own part, as real blendshapes share regions)."""
    rng = np.random.default_rng(seed)
    neutral = rng.normal(0, 0.05, (v, 3)).astype(np.float32)
    base = rng.normal(0, 0.003, (c, v, 3))
    deltas = (base + 0.6 * np.einsum("cd,dvk->cvk", rng.uniform(0, 1, (c, c)) / c, base)) if correlated else base
    names = [f"shape{i:02d}" for i in range(c)]
    path = str(tmp_path / "bs_skin.npz")
    np.savez(path, poseNames=["neutral", *names], neutral=neutral, rig_version="1.0",
             **{n: d.astype(np.float32) for n, d in zip(names, deltas, strict=True)})
    return load_rig(path)


def generated_weights(t, c, seed=1):
    """(T, C) weights in [0, 1] with about a fifth exactly 0 and a fifth exactly 1."""
    return np.random.default_rng(seed).uniform(-0.3, 1.3, (t, c)).clip(0, 1).astype(np.float32)


def decode64(rig, weights):
    """neutral + Σ w·delta in float64, computed here."""
    return rig.neutral.astype(np.float64) + np.einsum("tc,cvk->tvk", np.asarray(weights, np.float64),
                                                      rig.deltas.astype(np.float64))


def rms(error):
    return np.sqrt((error ** 2).sum(axis=2).mean(axis=1))


@pytest.mark.parametrize("correlated", [False, True])
def test_noise_free_weights_recovered_exactly(tmp_path, correlated):
    rig = synthetic_rig(tmp_path, c=52, v=600, correlated=correlated)
    w = generated_weights(300, 52)
    assert (w == 0).mean() > 0.1 and (w == 1).mean() > 0.1
    fit = fit_weights(rig, decode64(rig, w).astype(np.float32))
    assert fit.weights.dtype == np.float32 and fit.weights.shape == (300, 52)
    np.testing.assert_allclose(fit.weights, w, rtol=0, atol=1e-5)
    assert fit.weights.min() >= 0 and fit.weights.max() <= 1
    assert fit.residual.max() < 1e-7  # float32 vertices: ~1e-8 m of rounding


def test_noisy_residual_is_the_rms_of_the_fitted_decode(tmp_path):
    rig = synthetic_rig(tmp_path)
    w = generated_weights(40, 12)
    frames = (decode64(rig, w) + np.random.default_rng(2).normal(0, 0.001, (40, 400, 3))).astype(np.float32)
    fit = fit_weights(rig, frames)
    expected = rms(decode64(rig, fit.weights) - frames.astype(np.float64))
    np.testing.assert_allclose(fit.residual, expected, rtol=1e-9)
    assert fit.residual.dtype == np.float64 and 0.0015 < fit.residual.mean() < 0.002  # √3 · 1 mm, less the fit


def _stacked(rig, frames, l2, smooth):
    """The whole objective (fit.py's docstring) as one linear least-squares system in T·C unknowns."""
    t, c = len(frames), len(rig.names)
    d = rig.deltas.reshape(c, -1).astype(np.float64)
    scale = (d * d).sum() / c
    rows = [np.kron(np.eye(t), d.T / np.sqrt(scale))]
    rhs = [((frames.reshape(t, -1) - rig.neutral.reshape(-1)) / np.sqrt(scale)).reshape(-1)]
    if l2:
        rows.append(np.sqrt(l2) * np.eye(t * c))
        rhs.append(np.zeros(t * c))
    if smooth:
        diff = np.eye(t)[1:] - np.eye(t)[:-1]
        rows.append(np.sqrt(smooth) * np.kron(diff, np.eye(c)))
        rhs.append(np.zeros((t - 1) * c))
    return np.vstack(rows), np.concatenate(rhs)


@pytest.mark.parametrize(("l2", "smooth"), [(0.0, 0.0), (0.05, 0.0), (0.0, 0.5), (0.01, 2.0)])
def test_the_optimum_of_the_stated_objective(tmp_path, l2, smooth):
    rig = synthetic_rig(tmp_path, c=6, v=50)
    w = generated_weights(9, 6)
    frames = (decode64(rig, w) + np.random.default_rng(3).normal(0, 0.002, (9, 50, 3))).astype(np.float32)
    fit = fit_weights(rig, frames, l2=l2, smooth=smooth)
    a, b = _stacked(rig, frames.astype(np.float64), l2, smooth)
    reference = lsq_linear(a, b, bounds=(0, 1), tol=1e-14, method="bvls").x.reshape(9, 6)
    np.testing.assert_allclose(fit.weights, reference, rtol=0, atol=1e-5)
    assert fit.converged and (fit.sweeps > 0) == (smooth > 0)
    if smooth < 1:
        assert ((fit.weights == 0) | (fit.weights == 1)).any()  # the bounds are active


def test_unbounded_is_least_squares(tmp_path):
    rig = synthetic_rig(tmp_path, c=8, v=60)
    frames = decode64(rig, np.random.default_rng(4).normal(0, 2, (5, 8))).astype(np.float32)
    frames += np.random.default_rng(5).normal(0, 0.001, frames.shape).astype(np.float32)
    fit = fit_weights(rig, frames, bounds=None)
    d = rig.deltas.reshape(8, -1).astype(np.float64).T
    expected = np.linalg.lstsq(d, (frames.reshape(5, -1) - rig.neutral.reshape(-1)).T.astype(np.float64),
                               rcond=None)[0].T
    np.testing.assert_allclose(fit.weights, expected, rtol=0, atol=1e-5)


def test_other_bounds(tmp_path):
    rig = synthetic_rig(tmp_path, c=8, v=60)
    w = np.random.default_rng(6).uniform(-1.5, 1.5, (20, 8)).clip(-1, 1).astype(np.float32)
    fit = fit_weights(rig, decode64(rig, w).astype(np.float32), bounds=(-1.0, 1.0))
    np.testing.assert_allclose(fit.weights, w, rtol=0, atol=1e-5)


def test_dependent_channels_need_l2(tmp_path):
    rig = synthetic_rig(tmp_path, c=4, v=30)
    deltas = rig.deltas.copy()
    deltas[3] = deltas[0] + deltas[1]
    twin = type(rig)(names=rig.names, neutral=rig.neutral, deltas=deltas, faces=None, source=rig.source,
                     sha256=rig.sha256)
    frames = decode64(twin, generated_weights(3, 4)).astype(np.float32)
    with pytest.raises(InputError) as e:
        fit_weights(twin, frames)
    assert str(e.value) == (f"{rig.source}: the rig's 4 deltas are not linearly independent (a channel is zero or a "
                            "mix of others): the weights are not unique; give an l2 weight > 0")
    assert fit_weights(twin, frames, l2=1e-3).weights.shape == (3, 4)


def test_frames_of_another_topology(tmp_path):
    rig = synthetic_rig(tmp_path, c=4, v=30)
    with pytest.raises(InputError) as e:
        fit_weights(rig, np.zeros((2, 29, 3), np.float32))
    assert str(e.value) == f"{rig.source}: frames of shape (29, 3) for a rig of 30 vertices"
    with pytest.raises(UsageError):
        fit_weights(rig, np.zeros((2, 30, 3), np.float32), l2=-1)
