"""gsc_torch.geometry against brute force (dense sampling of the segments) and closed forms."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gsc_torch.geometry import (
    arc_length,
    closest_approach,
    point_at_arc_length,
    point_polyline_distance,
    point_segment_distance,
    polyline_length,
    project_onto_polyline,
    segment_parameter,
)

D = torch.float64
coord = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)
point = st.tuples(coord, coord)
DENSE = torch.linspace(0.0, 1.0, 2001, dtype=D)  # parameter step 5e-4: error <= 5e-4 |b - a| / 2
DEGENERATE = 1e-6  # segments shorter than sqrt(eps) = 1e-6 count as their start point


def dense(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``(... x S x 2)`` points of the segment ``a -> b``, densely sampled."""
    return a.unsqueeze(-2) + DENSE[:, None] * (b - a).unsqueeze(-2)


def brute_distance(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (dense(a, b) - p.unsqueeze(-2)).norm(dim=-1).amin(-1)


@settings(max_examples=100, deadline=None)
@given(point, point, point)
def test_point_segment_distance_matches_dense_sampling(p, a, b):
    p, a, b = (torch.tensor(x, dtype=D) for x in (p, a, b))
    d = point_segment_distance(p, a, b)
    tol = 5e-4 * float((b - a).norm()) / 2 + 1e-12
    assert float(d) <= float(brute_distance(p, a, b)) + DEGENERATE  # the exact minimum is never above a sample
    assert float(d) >= float(brute_distance(p, a, b)) - tol
    t = segment_parameter(p, a, b)
    assert 0.0 <= float(t) <= 1.0
    assert math.isclose(float((a + t * (b - a) - p).norm()), float(d), rel_tol=1e-9, abs_tol=1e-9)


@settings(max_examples=100, deadline=None)
@given(point, point, point, point)
def test_closest_approach_matches_dense_sampling_of_both_motions(a, b, c, d):
    a, b, c, d = (torch.tensor(x, dtype=D) for x in (a, b, c, d))
    got = float(closest_approach(a, b, c, d))
    brute = (dense(a, b) - dense(c, d)).norm(dim=-1).amin(-1)
    tol = 5e-4 * float(((b - a) - (d - c)).norm()) / 2 + 1e-12
    assert got <= float(brute) + DEGENERATE and got >= float(brute) - tol


def test_closed_forms():
    a, b = torch.tensor([0.0, 0.0], dtype=D), torch.tensor([4.0, 0.0], dtype=D)
    pts = torch.tensor([[1.0, 3.0], [-3.0, 4.0], [7.0, -4.0], [2.0, 0.0]], dtype=D)
    # above the middle: the height; beyond an end: the distance to that end
    assert torch.allclose(point_segment_distance(pts, a, b), torch.tensor([3.0, 5.0, 5.0, 0.0], dtype=D))
    assert torch.allclose(segment_parameter(pts, a, b), torch.tensor([0.25, 0.0, 1.0, 0.5], dtype=D))
    # a degenerate segment is its start point
    assert float(point_segment_distance(pts[0], a, a)) == 10.0**0.5
    assert float(segment_parameter(pts[0], a, a)) == 0.0
    # head-on walkers 10 m apart at 1 m/s each over 4 s get 2 m close; over 6 s they meet
    assert (
        float(closest_approach(a, torch.tensor([4.0, 0.0], dtype=D), torch.tensor([10.0, 0.0], dtype=D), torch.tensor([6.0, 0.0], dtype=D)))
        == 2.0
    )
    assert (
        float(closest_approach(a, torch.tensor([6.0, 0.0], dtype=D), torch.tensor([10.0, 0.0], dtype=D), torch.tensor([4.0, 0.0], dtype=D)))
        == 0.0
    )
    # a static second point: the point-to-segment distance
    assert torch.equal(closest_approach(a, b, pts, pts), point_segment_distance(pts, a, b))


def test_polyline_arc_length_projection_and_resampling_closed_forms():
    # an L: 3 m east then 4 m north
    line = torch.tensor([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]], dtype=D)
    assert torch.equal(arc_length(line), torch.tensor([0.0, 3.0, 7.0], dtype=D))
    assert float(polyline_length(line)) == 7.0
    pr = project_onto_polyline(torch.tensor([[1.0, -2.0], [5.0, 1.0], [2.5, 0.5], [9.0, 9.0]], dtype=D), line)
    assert torch.allclose(pr.arc_length, torch.tensor([1.0, 4.0, 2.5, 7.0], dtype=D))
    assert torch.allclose(pr.point, torch.tensor([[1.0, 0.0], [3.0, 1.0], [2.5, 0.0], [3.0, 4.0]], dtype=D))
    assert torch.allclose(pr.distance, torch.tensor([2.0, 2.0, 0.5, math.hypot(6.0, 5.0)], dtype=D))
    assert pr.segment.tolist() == [0, 1, 0, 1]
    s = torch.tensor([-1.0, 0.0, 1.5, 3.0, 5.0, 7.0, 100.0], dtype=D)
    out = point_at_arc_length(line, s)
    expected = torch.tensor([[0.0, 0.0], [0.0, 0.0], [1.5, 0.0], [3.0, 0.0], [3.0, 2.0], [3.0, 4.0], [3.0, 4.0]], dtype=D)
    assert torch.allclose(out, expected)
    assert torch.equal(out[3], line[1])  # an inner vertex exactly
    # repeated vertices (a pause) do not divide by zero
    paused = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [2.0, 0.0]], dtype=D)
    assert torch.allclose(point_at_arc_length(paused, torch.tensor([0.5, 1.0, 1.5], dtype=D))[:, 0], torch.tensor([0.5, 1.0, 1.5], dtype=D))
    assert float(point_polyline_distance(torch.tensor([1.0, 1.0], dtype=D), line[:1])) == 2.0**0.5


@settings(max_examples=100, deadline=None)
@given(st.lists(point, min_size=2, max_size=6), point)
def test_projection_is_the_nearest_point_of_every_segment(verts, p):
    line, p = torch.tensor(verts, dtype=D), torch.tensor(p, dtype=D)
    pr = project_onto_polyline(p, line)
    brute = brute_distance(p, line[:-1], line[1:]).amin()
    assert float(pr.distance) <= float(brute) + DEGENERATE
    assert math.isclose(float(point_polyline_distance(p, line)), float(pr.distance), rel_tol=0, abs_tol=0)
    assert math.isclose(float((pr.point - p).norm()), float(pr.distance), rel_tol=1e-9, abs_tol=1e-9)
    # walking the projection's arc length along the line returns to the projected point
    back = point_at_arc_length(line, pr.arc_length[None])[0]
    assert torch.allclose(back, pr.point, atol=DEGENERATE)
    assert 0.0 <= float(pr.arc_length) <= float(polyline_length(line)) + 1e-9


@settings(max_examples=100, deadline=None)
@given(st.lists(point, min_size=2, max_size=6), st.lists(st.floats(-5.0, 80.0), min_size=1, max_size=5))
def test_resampled_points_lie_on_the_line_at_their_arc_length(verts, s):
    line, s = torch.tensor(verts, dtype=D), torch.tensor(s, dtype=D)
    total = float(polyline_length(line))
    out = point_at_arc_length(line, s)
    assert out.shape == (len(s), 2)
    assert (point_polyline_distance(out, line) <= DEGENERATE).all()
    along = project_onto_polyline(out, line).arc_length
    # the arc length is recovered where the line does not pass the same point twice; always for straight lines
    if line.shape[0] == 2:
        assert torch.allclose(along, s.clamp(0.0, total), atol=DEGENERATE)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("batch", [(), (3,), (2, 3)])
def test_batch_shapes_dtypes_and_broadcasting(batch, dtype):
    g = torch.Generator().manual_seed(0)
    lines = torch.randn(*batch, 5, 2, generator=g, dtype=D).to(dtype)
    p = torch.randn(*batch, 2, generator=g, dtype=D).to(dtype)
    pr = project_onto_polyline(p, lines)
    assert pr.arc_length.shape == batch and pr.point.shape == (*batch, 2) and pr.segment.dtype == torch.int64
    assert pr.arc_length.dtype == dtype and arc_length(lines).shape == (*batch, 5)
    s = torch.rand(*batch, 4, generator=g, dtype=D).to(dtype)
    assert point_at_arc_length(lines, s).shape == (*batch, 4, 2)
    # each batch member alone gives the same as the batch
    flat_l, flat_p = lines.reshape(-1, 5, 2), p.reshape(-1, 2)
    one = torch.stack([project_onto_polyline(flat_p[i], flat_l[i]).distance for i in range(flat_l.shape[0])])
    assert torch.equal(one.reshape(batch), pr.distance)
    # many points against one polyline: broadcasting
    many = project_onto_polyline(torch.randn(7, *batch, 2, generator=g, dtype=D).to(dtype), lines)
    assert many.distance.shape == (7, *batch)
    seg = point_segment_distance(torch.randn(7, *(1,) * len(batch), 2, dtype=dtype), lines[..., 0, :], lines[..., 1, :])
    assert seg.shape == (7, *batch)
