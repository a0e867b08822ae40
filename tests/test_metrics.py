import numpy as np
import pytest

from fxh_model import metrics


def test_mve_lve_fdd_by_hand():
    gt = np.zeros((2, 3, 3))
    pred = np.zeros((2, 3, 3))
    pred[0, 0] = [3, 4, 0]      # error 5
    pred[0, 1] = [0, 0, 1]      # error 1
    pred[1, 2] = [0, 2, 0]      # error 2
    assert metrics.vertex_errors(pred, gt).mean() == pytest.approx((5 + 1 + 2) / 6)
    # LVE: max over lip vertices {0, 1} of the squared error, per frame
    np.testing.assert_allclose(metrics.lve_per_frame(pred, gt, np.array([0, 1])), [25.0, 0.0])
    np.testing.assert_allclose(metrics.lve_per_frame(pred, gt, np.array([1, 2])), [1.0, 4.0])
    # FDD: std over time of ||x_t - template||^2 per upper vertex, mean, gt minus pred
    template = np.zeros((3, 3))
    gt_motion = np.zeros((2, 3, 3))
    gt_motion[1, 0] = [0, 0, 2]  # ||.||^2 goes 0 → 4 on vertex 0: population std 2
    upper = np.array([0, 1])
    assert metrics.dynamism(gt_motion, template, upper) == pytest.approx((2.0 + 0.0) / 2)
    # pred: vertex 0 goes 25 → 0 (std 12.5), vertex 1 goes 1 → 0 (std 0.5)
    assert metrics.fdd(pred, gt_motion, template, upper) == pytest.approx(1.0 - (12.5 + 0.5) / 2)


def test_surface_distance_closed_form():
    pytest.importorskip("pymeshlab")
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    # above the square: the height; beside it: the distance to the nearest edge or corner
    pred = np.array([[0.5, 0.5, 0.3], [0.2, 0.7, -0.4], [2.0, 0.5, 0.0], [1.3, 1.4, 0.0]])
    d = metrics.surface_distances(pred, square, faces)
    np.testing.assert_allclose(d, [0.3, 0.4, 1.0, 0.5], atol=1e-6)
    seq_gt = np.stack([square, square])
    seq_pred = np.stack([pred, square])
    assert metrics.mean_face_vertex_error(seq_pred, seq_gt, faces) == pytest.approx((0.55 + 0.0) / 2, abs=1e-6)
