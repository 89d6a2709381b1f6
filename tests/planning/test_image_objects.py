"""Objects found in an image against the bare table: regions, centroids, colours, keypoint owners, pairing."""

from __future__ import annotations

import numpy as np

from kinet_manip.planning.image_objects import find_objects, pair

TABLE = (200, 200, 200)
RED, BLUE = (220, 30, 30), (30, 40, 210)


def _image(squares: list[tuple[int, int, int, tuple[int, int, int]]]) -> tuple[np.ndarray, np.ndarray]:
    """A 32 x 32 table with squares (u0, v0, side, colour) drawn on it, and its occupied mask."""
    image = np.full((32, 32, 3), TABLE, dtype=np.uint8)
    for u0, v0, side, colour in squares:
        image[v0:v0 + side, u0:u0 + side] = colour
    occupied = np.abs(image.astype(int) - np.array(TABLE)).max(axis=2) > 24
    return image, occupied


def test_each_region_is_one_object_with_its_centroid_colour_and_size():
    image, occupied = _image([(2, 3, 4, RED), (20, 10, 5, BLUE), (30, 30, 1, RED)])  # the last: a 1 px speck
    objects = find_objects(image, occupied)
    assert len(objects) == 2
    np.testing.assert_allclose(objects.centroids, [[3.5, 4.5], [22.0, 12.0]])
    np.testing.assert_allclose(objects.colours * 255, [RED, BLUE], atol=1e-6)
    assert objects.sizes.tolist() == [16, 25]
    assert objects.labels[31, 31] == 0 and objects.labels[4, 3] == 1 and objects.labels[12, 22] == 2


def test_keypoints_belong_to_the_object_they_lie_on_or_touch():
    image, occupied = _image([(2, 3, 4, RED), (20, 10, 5, BLUE)])
    objects = find_objects(image, occupied)
    owners = objects.owners(np.array([[3.0, 4.0], [22.0, 12.0], [6.4, 4.0], [12.0, 25.0], [25.2, 12.0]]))
    # on red, on blue, 1.4 px right of red's edge (attached), on bare table far away, 1.2 px past blue
    assert owners.tolist() == [0, 1, 0, -1, 1]


def test_no_objects_on_a_bare_table():
    image, occupied = _image([])
    objects = find_objects(image, occupied)
    assert len(objects) == 0
    assert objects.owners(np.array([[5.0, 5.0]])).tolist() == [-1]
    rows, columns = pair(objects, objects)
    assert len(rows) == len(columns) == 0


def test_pairing_follows_colour_not_position():
    current = find_objects(*_image([(2, 3, 4, RED), (20, 10, 4, BLUE)]))
    swapped = find_objects(*_image([(2, 3, 4, BLUE), (20, 10, 4, RED)]))
    rows, columns = pair(current, swapped)
    assert dict(zip(rows.tolist(), columns.tolist())) == {0: 1, 1: 0}
    # two look-alikes: position breaks the tie
    twins = find_objects(*_image([(2, 3, 4, RED), (20, 10, 4, RED)]))
    moved = find_objects(*_image([(3, 3, 4, RED), (21, 11, 4, RED)]))
    rows, columns = pair(twins, moved)
    assert dict(zip(rows.tolist(), columns.tolist())) == {0: 0, 1: 1}
    # one object fewer in the goal (two that touch show as one): the surplus stays unpaired
    one = find_objects(*_image([(20, 10, 4, BLUE)]))
    rows, columns = pair(current, one)
    assert rows.tolist() == [1] and columns.tolist() == [0]
