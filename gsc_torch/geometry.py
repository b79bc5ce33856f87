"""Planar geometry of points, segments and polylines, batched, in torch only.

The planner, the metrics and the evaluation scenarios all measure distances to segments, project
points onto routes and walk routes by arc length; this module is the one home of those pieces.

Shapes: ``...`` are batch dimensions (they broadcast), ``V`` the vertices of a polyline, ``T``
query points along it; the last dimension (size 2) is the plane. A segment ``a -> b`` is the
set ``a + t (b - a)``, ``t in [0, 1]``; a polyline ``(... x V x 2)`` is the chain of its
``V - 1`` segments. Results keep the dtype and device of the inputs.

Degenerate segments (squared length at most ``eps``) count as the point ``a``: their parameter is
``0``. Every function takes that ``eps`` so that callers keep their tolerance.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

__all__ = [
    "PolylineProjection",
    "segment_parameter",
    "point_segment_distance",
    "closest_approach",
    "point_polyline_distance",
    "project_onto_polyline",
    "arc_length",
    "polyline_length",
    "point_at_arc_length",
]


def _parameter(r0: torch.Tensor, v: torch.Tensor, eps: float) -> torch.Tensor:
    """``t in [0, 1]`` minimising ``|r0 + t v|`` (``r0, v: (... x 2)`` -> ``(...)``)."""
    vv = (v * v).sum(-1)
    t = (-(r0 * v).sum(-1) / vv.clamp_min(eps)).clamp(0.0, 1.0)
    return torch.where(vv > eps, t, torch.zeros_like(t))


def _origin_distance(r0: torch.Tensor, v: torch.Tensor, eps: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Distance from the origin to the segment ``r0 -> r0 + v`` and the parameter of its closest point."""
    t = _parameter(r0, v, eps)
    return (r0 + t.unsqueeze(-1) * v).norm(dim=-1), t


def segment_parameter(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor, *, eps: float = 1e-12) -> torch.Tensor:
    """Parameter of the point of segment ``a -> b`` closest to ``p``.

    Args:
        p: ``(... x 2)`` points.
        a: ``(... x 2)`` segment starts.
        b: ``(... x 2)`` segment ends.
        eps: squared lengths at most ``eps`` make a segment degenerate (parameter ``0``).

    Returns:
        ``(...)`` ``t in [0, 1]``: the closest point is ``a + t (b - a)``.
    """
    return _parameter(a - p, b - a, eps)


def point_segment_distance(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor, *, eps: float = 1e-12) -> torch.Tensor:
    """Euclidean distance from points to segments.

    Args:
        p: ``(... x 2)`` points.
        a: ``(... x 2)`` segment starts.
        b: ``(... x 2)`` segment ends.
        eps: degenerate-segment threshold on the squared length (see the module docstring).

    Returns:
        ``(...)`` ``min_t |a + t (b - a) - p|``.

    Example:
        >>> point_segment_distance(torch.tensor([1.0, 1.0]), torch.zeros(2), torch.tensor([2.0, 0.0]))
        tensor(1.)
    """
    return _origin_distance(a - p, b - a, eps)[0]


def closest_approach(a: torch.Tensor, b: torch.Tensor, c: torch.Tensor, d: torch.Tensor, *, eps: float = 1e-12) -> torch.Tensor:
    """Smallest distance between two points moving linearly over one step, ``a -> b`` and ``c -> d``.

    Both move at constant velocity over the same interval, so their difference moves along the
    segment ``(a - c) -> (b - d)``, and this is its distance to the origin: ``min over tau in
    [0, 1]`` of ``|(a + tau (b - a)) - (c + tau (d - c))|``. With ``c == d`` it is the distance
    from ``c`` to the segment ``a -> b`` (:func:`point_segment_distance`).

    Args:
        a, b: ``(... x 2)`` the first point's start and end.
        c, d: ``(... x 2)`` the second point's start and end.
        eps: degenerate threshold on the squared relative displacement.

    Returns:
        ``(...)`` the distance of closest approach.
    """
    return _origin_distance(a - c, (b - a) - (d - c), eps)[0]


def point_polyline_distance(p: torch.Tensor, polyline: torch.Tensor, *, eps: float = 1e-12) -> torch.Tensor:
    """Distance from points to polylines (the smallest over their segments).

    Args:
        p: ``(... x 2)`` points.
        polyline: ``(... x V x 2)`` vertices, ``V >= 1`` (one vertex: the distance to it).
        eps: degenerate-segment threshold.

    Returns:
        ``(...)`` distances.
    """
    if polyline.shape[-2] == 1:
        return (polyline[..., 0, :] - p).norm(dim=-1)
    return project_onto_polyline(p, polyline, eps=eps).distance


class PolylineProjection(NamedTuple):
    """What :func:`project_onto_polyline` returns (shapes for points ``(... x 2)``).

    Attributes:
        arc_length: ``(...)`` arc length from the first vertex to the closest point.
        point: ``(... x 2)`` the closest point of the polyline.
        distance: ``(...)`` its distance to the query point.
        segment: ``(...)`` int64 index of the segment it lies on (the first of equally close ones).
    """

    arc_length: torch.Tensor
    point: torch.Tensor
    distance: torch.Tensor
    segment: torch.Tensor


def project_onto_polyline(p: torch.Tensor, polyline: torch.Tensor, *, eps: float = 1e-12) -> PolylineProjection:
    """Closest point of each polyline to each point, with its arc length along the polyline.

    Args:
        p: ``(... x 2)`` points.
        polyline: ``(... x V x 2)`` vertices, ``V >= 2``.
        eps: degenerate-segment threshold.

    Returns:
        :class:`PolylineProjection`; the arc length is that of :func:`arc_length` at the segment's
        start plus the parameter times the segment's length.
    """
    a = polyline[..., :-1, :]
    v = polyline[..., 1:, :] - a  # ... x V-1 x 2
    dist, t = _origin_distance(a - p.unsqueeze(-2), v, eps)  # ... x V-1 (the broadcast batch shape)
    j = dist.argmin(-1, keepdim=True)
    seg_len = v.norm(dim=-1)
    cum = torch.cat([seg_len.new_zeros(seg_len.shape[:-1] + (1,)), seg_len.cumsum(-1)], -1)
    a, v = a.expand(*dist.shape, 2), v.expand(*dist.shape, 2)
    seg_len, cum = seg_len.expand(dist.shape), cum.expand(*dist.shape[:-1], cum.shape[-1])
    tj = t.gather(-1, j)
    s = cum.gather(-1, j) + tj * seg_len.gather(-1, j)
    jj = j.unsqueeze(-1).expand(*j.shape, 2)
    point = a.gather(-2, jj) + tj.unsqueeze(-1) * v.gather(-2, jj)
    return PolylineProjection(s.squeeze(-1), point.squeeze(-2), dist.gather(-1, j).squeeze(-1), j.squeeze(-1))


def arc_length(polyline: torch.Tensor) -> torch.Tensor:
    """Cumulative arc length at each vertex.

    Args:
        polyline: ``(... x V x 2)`` vertices.

    Returns:
        ``(... x V)``: ``0`` at the first vertex, the polyline's length at the last.
    """
    seg = (polyline[..., 1:, :] - polyline[..., :-1, :]).norm(dim=-1)
    return torch.cat([seg.new_zeros(seg.shape[:-1] + (1,)), seg.cumsum(-1)], -1)


def polyline_length(polyline: torch.Tensor) -> torch.Tensor:
    """Total length ``(...)`` of polylines ``(... x V x 2)`` (the sum of their segments' lengths)."""
    return (polyline[..., 1:, :] - polyline[..., :-1, :]).norm(dim=-1).sum(-1)


def point_at_arc_length(
    polyline: torch.Tensor, s: torch.Tensor, *, cumulative: torch.Tensor | None = None, eps: float = 1e-12
) -> torch.Tensor:
    """Points at arc lengths ``s`` along polylines (arc-length resampling).

    Each query walks the polyline from its first vertex; queries beyond its length stop at its
    last vertex, negative ones stay at the first. A query at the arc length of a vertex other
    than the last gives that vertex exactly (the last: within rounding).

    Args:
        polyline: ``(... x V x 2)`` vertices, ``V >= 2``.
        s: ``(... x T)`` arc lengths (the same batch shape as the polyline).
        cumulative: ``(... x V)`` :func:`arc_length` of the polyline, if already computed.
        eps: segments shorter than ``eps`` (in arc length) are not divided by.

    Returns:
        ``(... x T x 2)`` points.

    Example:
        >>> line = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
        >>> point_at_arc_length(line, torch.tensor([0.5, 1.5, 9.0]))
        tensor([[0.5000, 0.0000],
                [1.0000, 0.5000],
                [1.0000, 1.0000]])
    """
    cum = arc_length(polyline) if cumulative is None else cumulative
    V = polyline.shape[-2]
    s = torch.minimum(s, cum[..., -1:])
    j = torch.searchsorted(cum.contiguous(), s.contiguous(), right=True).clamp(1, V - 1)
    c0, c1 = cum.gather(-1, j - 1), cum.gather(-1, j)
    f = ((s - c0) / (c1 - c0).clamp_min(eps)).clamp(0.0, 1.0)
    shape = (*j.shape, 2)
    p0 = polyline.gather(-2, (j - 1).unsqueeze(-1).expand(shape))
    p1 = polyline.gather(-2, j.unsqueeze(-1).expand(shape))
    return p0 + f.unsqueeze(-1) * (p1 - p0)
