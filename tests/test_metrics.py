import os
import subprocess
import sys

import llvmlite.binding as llvm
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fxh_model.evaluation import metrics
from fxh_model.evaluation.surface import SurfaceDistance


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


SURFACE_DISTANCES = {"fxh": lambda points, gt, faces: SurfaceDistance(gt, faces).distances(gt, points),
                     "pymeshlab": metrics.meshlab_surface_distances}


@pytest.mark.parametrize("implementation", list(SURFACE_DISTANCES))
def test_surface_distance_closed_form(implementation):
    pytest.importorskip("numba" if implementation == "fxh" else implementation)
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    # above the square: the height; beside it: the distance to the nearest edge or corner
    pred = np.array([[0.5, 0.5, 0.3], [0.2, 0.7, -0.4], [2.0, 0.5, 0.0], [1.3, 1.4, 0.0]])
    d = SURFACE_DISTANCES[implementation](pred, square, faces)
    np.testing.assert_allclose(d, [0.3, 0.4, 1.0, 0.5], atol=1e-6 if implementation == "pymeshlab" else 1e-15)


def one_triangle(points, *corners):
    return SurfaceDistance(np.array(corners, float), np.array([[0, 1, 2]])).distances(np.array(corners, float), points)


def test_point_triangle_distance_in_every_region():
    a, b, c = [0.0, 0, 0], [2.0, 0, 0], [0.0, 2, 0]
    points = np.array([[0.5, 0.5, -3.0],   # above the inside: the height
                       [2.0, 2.0, 0.0],    # beyond the hypotenuse: to its midpoint (1, 1)
                       [-1.0, -1.0, 1.0],  # past corner a
                       [3.0, -4.0, 0.0],   # past corner b: to (2, 0)
                       [-1.0, 3.0, 2.0],   # past corner c: to (0, 2)
                       [1.0, -2.0, 0.0],   # below edge ab: to (1, 0)
                       [-0.5, 1.0, 0.0],   # left of edge ac: to (0, 1)
                       [1.0, 1.0, 0.0]])   # on the hypotenuse
    np.testing.assert_allclose(one_triangle(points, a, b, c), [3.0, np.sqrt(2), np.sqrt(3), np.sqrt(1 + 16),
                                                               np.sqrt(1 + 1 + 4), 2.0, 0.5, 0.0], rtol=1e-15,
                               atol=1e-15)


def test_a_triangle_of_zero_area_is_its_edges_and_a_non_finite_point_is_nan():
    a, b = [0.0, 0, 0], [2.0, 0, 0]
    np.testing.assert_allclose(one_triangle(np.array([[1.0, 1.0, 0.0], [3.0, 0.0, 0.0]]), a, b, [1.0, 0, 0]),
                               [1.0, 1.0])  # three corners on a line: its longest edge
    np.testing.assert_allclose(one_triangle(np.array([[0.0, 0.0, 5.0]]), a, a, a), [5.0])  # a point
    d = one_triangle(np.array([[np.nan, 0, 0], [0, np.inf, 0], [0.5, 0.5, 1.0]]), a, b, [0.0, 2, 0])
    assert np.isnan(d[:2]).all() and d[2] == 1.0


@settings(max_examples=60, deadline=None)
@given(data=st.data(), n_vertices=st.integers(3, 40), n_faces=st.integers(1, 60), n_points=st.integers(1, 50))
def test_any_mesh_and_points_match_brute_force(data, n_vertices, n_faces, n_points):
    """Random meshes (repeated corners and zero-area triangles included, coordinates on a coarse
    grid so that ties happen) and random points, either as a mesh of the topology (the bounded
    path) or as any points: the distances are brute force's."""
    from kit import brute_force_distances

    coordinate = st.integers(-8, 8).map(float)
    vertices = np.array(data.draw(st.lists(st.tuples(coordinate, coordinate, coordinate), min_size=n_vertices,
                                           max_size=n_vertices)))
    faces = np.array(data.draw(st.lists(st.tuples(*[st.integers(0, n_vertices - 1)] * 3), min_size=n_faces,
                                        max_size=n_faces)))
    count = data.draw(st.sampled_from([n_points, n_vertices]))  # any points, or a mesh of the topology
    points = np.array(data.draw(st.lists(st.tuples(coordinate, coordinate, coordinate), min_size=count,
                                         max_size=count))) / 3
    layout = np.array(data.draw(st.lists(st.tuples(coordinate, coordinate, coordinate), min_size=n_vertices,
                                         max_size=n_vertices)))  # the hierarchy from another frame
    got = SurfaceDistance(layout, faces).distances(vertices, points)
    np.testing.assert_allclose(got, brute_force_distances(points, vertices, faces), rtol=1e-12, atol=1e-12)


def segment_distances(points, a, b):
    """Closed form, float64: each point to the segment a–b."""
    t = np.clip(((points - a) @ (b - a)) / ((b - a) @ (b - a)), 0, 1)
    return np.linalg.norm(points - (a + t[:, None] * (b - a)), axis=1)


def test_a_sliver_is_measured_within_its_width_of_its_edges():
    """Corners collinear but for rounding, and slivers of height h: rounding makes their plane and
    weights meaningless, so the distance must come from points of the triangle itself — never
    nearer than the edges allow (the triangle lies within h of them), never farther."""
    rng = np.random.default_rng(0)
    points = rng.uniform(-2, 2, (4000, 3))
    d, a = np.array([0.1, 0.7, 0.3]), np.array([0.1, 0.2, 0.3])
    np.testing.assert_allclose(one_triangle(points, a, a + 0.37 * d, a + 1.91 * d),
                               segment_distances(points, a, a + 1.91 * d), rtol=0, atol=1e-9)
    for h in (1e-13, 1e-14, 1e-15):
        corners = [np.array(c) for c in ([0.0, 0, 0], [1.0, 0, 0], [0.3, h, h / 3])]
        edges = np.min([segment_distances(points, corners[i], corners[(i + 1) % 3]) for i in range(3)], axis=0)
        got = one_triangle(points, *corners)
        assert np.all(got <= edges + 1e-15) and np.all(got >= edges - 2 * h), h


@pytest.mark.parametrize("numba_first", [False, True])
def test_kernels_ask_for_512_bit_vectors_on_avx512(numba_first):
    """On a CPU with AVX-512 the kernels are compiled preferring 512-bit vectors (whether or not
    numba was imported first), unless the user chose the features; elsewhere nothing changes."""
    avx512 = "+avx512f" in llvm.get_host_cpu_features().flatten().split(",")
    probe = ("import numba\n" if numba_first else "") + (
        "from fxh_model.evaluation import surface_kernels\n"  # numba's one code generator, for all it compiles
        "from numba.core.registry import cpu_target\n"
        "print('-prefer-256-bit' in cpu_target.target_context.codegen()._tm_features.split(','))\n")
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CPU_FEATURES"}
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == [str(avx512)], out.stderr
    chosen = subprocess.run([sys.executable, "-c", probe], env={**env, "NUMBA_CPU_FEATURES": ""},
                            capture_output=True, text=True, check=True)
    assert chosen.stdout.split() == ["False"], chosen.stderr
