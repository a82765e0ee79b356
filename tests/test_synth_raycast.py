import math

import pytest
import torch

from warpsky.synth.raycast import ConvexPolyhedron, GroundDisk, Sphere, VerticalCylinder, cast
from warpsky.synth.world import static_shapes


def rays(*pairs):
    o = torch.tensor([p[0] for p in pairs], dtype=torch.float32)
    d = torch.nn.functional.normalize(torch.tensor([p[1] for p in pairs], dtype=torch.float32), dim=1)
    return o, d


def test_box_hits_faces_and_misses():
    box = ConvexPolyhedron.box((-2, -1.2, 0), (2, 1.2, 1.6), "wall")
    o, d = rays(((0, -10, 0.5), (0, 1, 0)), ((10, 0, 1), (-1, 0, 0)), ((0, 0, 5), (0, 0, -1)), ((0, -10, 2), (0, 1, 0)))
    t, n = box.intersect(o, d)
    assert t[:3].tolist() == pytest.approx([8.8, 8.0, 3.4], abs=1e-5)
    assert n[:3].tolist() == [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    assert math.isinf(t[3])


def test_gable_roof_slope():
    roof = static_shapes()[4]  # ridge at z = 2.3 over y = 0, eaves at y = +-1.35, z = 1.6
    o, d = rays(((0, 0, 5), (0, 0, -1)), ((0, -1.0, 5), (0, 0, -1)))
    t, n = roof.intersect(o, d)
    assert t[0].item() == pytest.approx(5 - 2.3, abs=1e-4)
    assert t[1].item() == pytest.approx(5 - (1.6 + 0.7 * 0.35 / 1.35), abs=1e-4)
    assert n[1].tolist() == pytest.approx([0, -0.7 / math.hypot(0.7, 1.35), 1.35 / math.hypot(0.7, 1.35)], abs=1e-5)


def test_cylinder_side_cap_and_sphere_and_ground():
    cyl = VerticalCylinder(0.0, -1.55, 0.12, 0.12, 1.4, "column")
    o, d = rays(((0, -5, 0.7), (0, 1, 0)), ((0, -1.55, 3), (0, 0, -1)), ((0, -5, 1.5), (0, 1, 0)))
    t, n = cyl.intersect(o, d)
    assert t[0].item() == pytest.approx(5 - 1.55 - 0.12, abs=1e-5) and n[0].tolist() == pytest.approx([0, -1, 0], abs=1e-5)
    assert t[1].item() == pytest.approx(3 - 1.4, abs=1e-5) and n[1].tolist() == [0, 0, 1]
    assert math.isinf(t[2])
    sph = Sphere((1, 2, 3), 0.5, "x")
    o, d = rays(((1, 2, 0), (0, 0, 1)),)
    t, n = sph.intersect(o, d)
    assert t.item() == pytest.approx(2.5, abs=1e-5) and n[0].tolist() == pytest.approx([0, 0, -1], abs=1e-5)
    g = GroundDisk(8.0, "ground")
    o, d = rays(((0, 0, 2), (1, 0, -1)), ((0, 0, 2), (10, 0, -1)), ((0, 0, 2), (0, 0, 1)))
    t, _ = g.intersect(o, d)
    assert t[0].item() == pytest.approx(2 * math.sqrt(2), abs=1e-5)
    assert math.isinf(t[1]) and math.isinf(t[2])  # beyond the disk; upwards


def test_cast_takes_the_nearest_shape():
    shapes = [ConvexPolyhedron.box((0, 5, 0), (1, 6, 1), "a"), ConvexPolyhedron.box((0, 2, 0), (1, 3, 1), "b")]
    o, d = rays(((0.5, 0, 0.5), (0, 1, 0)), ((0.5, 0, 5), (0, 1, 0)))
    t, n, i = cast(shapes, o, d)
    assert t[0].item() == pytest.approx(2.0) and i.tolist() == [1, -1] and math.isinf(t[1])
