"""The LiDAR class on the surface (surface/classes.py): each vertex takes the majority class of
its nearest points, a stray point does not decide it, and the class reaches every output that
can carry it (the formats' own readers check it in tests/test_outputs.py)."""

import numpy as np

from mpirecon.surface.classes import ASPRS_CLASSES, CLASS_NEIGHBOURS, class_name, vertex_classes


def test_a_vertex_takes_the_majority_of_its_nearest_points_not_a_stray_one():
    rng = np.random.default_rng(3)
    ground = np.column_stack([rng.uniform(0, 10, 2000), rng.uniform(0, 10, 2000),
                              np.zeros(2000)])
    classes = np.full(2000, 2, np.uint8)
    bird = np.argmin(np.linalg.norm(ground[:, :2] - [5, 5], axis=1))
    classes[bird] = 1  # one stray point right under the vertex
    roof = ground[:, 0] > 8  # a building along one side
    classes[roof] = 6
    vertices = np.array([[5.0, 5.0, 0.0], [9.0, 5.0, 0.0], [ground[bird, 0], ground[bird, 1],
                                                               0.0]])
    assert vertex_classes(vertices, ground, classes).tolist() == [2, 6, 2]


def test_a_tie_goes_to_the_class_of_the_nearest_of_the_tied():
    points = np.array([[1.0, 0, 0], [-2.0, 0, 0], [0, 3.0, 0], [0, -4.0, 0]])
    classes = np.array([5, 2, 2, 5], np.uint8)
    assert vertex_classes(np.zeros((1, 3)), points, classes, k=4).tolist() == [5]
    assert vertex_classes(np.zeros((1, 3)), points, classes[[1, 0, 3, 2]], k=4).tolist() == [2]


def test_classes_in_blocks_are_the_classes_at_once_and_names_cover_every_code(monkeypatch):
    from mpirecon.surface import classes as module

    rng = np.random.default_rng(5)
    points, vertices = rng.uniform(0, 50, (3000, 3)), rng.uniform(0, 50, (1000, 3))
    codes = rng.integers(0, 7, 3000).astype(np.uint8)
    whole = vertex_classes(vertices, points, codes)
    monkeypatch.setattr(module, "BLOCK", 97)
    assert np.array_equal(vertex_classes(vertices, points, codes), whole)
    assert CLASS_NEIGHBOURS > 2 and class_name(6) == ASPRS_CLASSES[6] == "Building"
    assert class_name(40) == "Reserved" and class_name(64) == "User Definable 64"
    assert vertex_classes(vertices[:3], np.zeros((0, 3)), np.zeros(0, np.uint8)).tolist() == \
        [1, 1, 1]
