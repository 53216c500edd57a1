"""csglab.theory: the exact solid, IoU and the concave-region error."""

import pytest
import torch

from csglab import theory as th


def test_exact_solid_and_errors():
    t = th.cube_minus_cube()
    assert th.solid_iou(t, t, resolution=32) == 1.0
    assert th.concave_error(t, t, n=300) < 0.003
    cube = th.cube_minus_cube().positives
    iou = th.solid_iou(cube, t, resolution=32)
    assert 0.8 < iou < 0.92  # the carved octant is ~1/8 of the cube
    assert th.concave_error(cube, t, n=300) > 0.05
    p, n = th.concave_points(t, 300)
    assert torch.allclose(n.norm(dim=-1), torch.ones(len(n)), atol=1e-4)
    assert bool((p > -0.06).all())  # on the carved octant's faces


def test_mixed_fit_recovers_the_solid():
    t = th.cube_minus_cube()
    s = th.shape_samples(t, 20_000)
    r = th.fit_shape(t, s, 1, 1, steps=60, progress=False)
    assert th.solid_iou(r.primitives, t, resolution=32) > 0.95


def test_fit_shape_from_a_random_start_or_near_the_answer():
    target = th.cube_minus_cube()
    samples = th.shape_samples(target, 5_000, seed=0)
    near = th.fit_shape(target, samples, 1, 1, steps=2, seed=0, progress=False)
    rand = th.fit_shape(target, samples, 1, 1, steps=2, seed=0, progress=False, start="random")
    assert not torch.allclose(near.primitives.center, rand.primitives.center)
    with pytest.raises(ValueError, match="start must be"):
        th.fit_shape(target, samples, 1, 1, steps=2, start="bogus")
