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


SURFACE_DISTANCES = {"open3d": lambda points, gt, faces: metrics.GroundTruthSurface(gt, faces).distances(points),
                     "pymeshlab": metrics.meshlab_surface_distances}


@pytest.mark.parametrize("implementation", list(SURFACE_DISTANCES))
def test_surface_distance_closed_form(implementation):
    pytest.importorskip(implementation)
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    # above the square: the height; beside it: the distance to the nearest edge or corner
    pred = np.array([[0.5, 0.5, 0.3], [0.2, 0.7, -0.4], [2.0, 0.5, 0.0], [1.3, 1.4, 0.0]])
    d = SURFACE_DISTANCES[implementation](pred, square, faces)
    np.testing.assert_allclose(d, [0.3, 0.4, 1.0, 0.5], atol=1e-6 if implementation == "pymeshlab" else 1e-15)


def test_point_triangle_distances_closed_form():
    a, b, c = np.array([0.0, 0, 0]), np.array([2.0, 0, 0]), np.array([0.0, 2, 0])
    points = np.array([[0.5, 0.5, -3.0],   # above the inside: the height
                       [2.0, 2.0, 0.0],    # beyond the hypotenuse: to its midpoint (1, 1)
                       [-1.0, -1.0, 1.0],  # past corner a
                       [3.0, -4.0, 0.0]])  # past corner b: to (2, 0)
    corners = [np.broadcast_to(x, points.shape) for x in (a, b, c)]
    np.testing.assert_allclose(metrics.point_triangle_distances(points, *corners), [3.0, np.sqrt(2), np.sqrt(3),
                                                                                     np.sqrt(1 + 16)], rtol=1e-15)
    # a degenerate triangle (all corners on a line) is its longest edge
    line = [np.broadcast_to(x, (1, 3)) for x in (a, b, (a + b) / 2)]
    np.testing.assert_allclose(metrics.point_triangle_distances(np.array([[1.0, 1.0, 0.0]]), *line), [1.0])
