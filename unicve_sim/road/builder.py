"""Helpers that turn carriageway descriptions into lanes and junction connectors."""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from unicve_sim.road.geometry import GeometryError, Path, fillet, wrap_angle
from unicve_sim.road.network import Lane, Road, RoadNetwork, link


def add_road(net: RoadNetwork, road: Road) -> None:
    """Create the lanes of ``road``: ``<id>/f<i>`` along the reference, ``<id>/b<i>`` against it.

    Index 0 is the kerb-side lane; the highest index runs next to the centre line and opposes the
    highest index of the other direction.
    """
    w = road.lane_width
    new: dict[str, Lane] = {}
    for i in range(road.lanes_forward):
        d = -(road.lanes_forward - i - 0.5) * w
        new[f"{road.id}/f{i}"] = Lane(f"{road.id}/f{i}", road.reference.offset(d, f"{road.id}/f{i}"), w,
                                      road.speed_limit, road.id, i)
    rev = road.reference.reversed()
    for i in range(road.lanes_backward):
        d = -(road.lanes_backward - i - 0.5) * w
        new[f"{road.id}/b{i}"] = Lane(f"{road.id}/b{i}", rev.offset(d, f"{road.id}/b{i}"), w,
                                      road.speed_limit, road.id, i)
    for side, n, other, n_other in (("f", road.lanes_forward, "b", road.lanes_backward),
                                    ("b", road.lanes_backward, "f", road.lanes_forward)):
        for i in range(n):
            lid = f"{road.id}/{side}{i}"
            kw = {}
            if i + 1 < n:
                kw["left"] = f"{road.id}/{side}{i + 1}"
            if i > 0:
                kw["right"] = f"{road.id}/{side}{i - 1}"
            if i == n - 1 and n_other > 0:
                kw["opposing"] = f"{road.id}/{other}{n_other - 1}"
            new[lid] = dataclasses.replace(new[lid], **kw)
    for k in new:
        if k in net.lanes:
            raise GeometryError(f"lane {k} defined twice")
    net.lanes.update(new)
    net.roads[road.id] = road


def classify_turn(h_in: float, h_out: float) -> str:
    turn = float(wrap_angle(h_out - h_in))
    if abs(turn) < np.radians(20):
        return "straight"
    if abs(abs(turn) - np.pi) < np.radians(20):
        return "u_turn"
    return "left" if turn > 0 else "right"


def connect(net: RoadNetwork, frm: str, to: str, junction: str | None, speed_limit: float) -> str:
    """Add a connector lane from the end of ``frm`` to the start of ``to`` and link the three lanes."""
    a, b = net.lane(frm), net.lane(to)
    cid = f"{junction or 'link'}:{frm}>{to}"
    path = fillet(a.path.end_pose, b.path.start_pose, cid)
    turn = classify_turn(a.path.end_pose[2], b.path.start_pose[2])
    net.lanes[cid] = Lane(cid, path, min(a.width, b.width), speed_limit, junction or "link", 0,
                          kind="connector", junction=junction, turn=turn)
    net.lanes.update(link(net.lanes, [(frm, cid), (cid, to)]))
    return cid


def connect_junction(net: RoadNetwork, junction: str, incoming: Sequence[Sequence[str]],
                     outgoing: Sequence[Sequence[str]], speed_limit: float) -> list[str]:
    """Standard movements of a junction: right turn from the kerb lane into the kerb lane, straight
    lane-to-lane, left turn from the innermost lane into the innermost lane.

    ``incoming[k]`` and ``outgoing[k]`` are arm k's lanes, kerb lane first.
    """
    made = []
    for k, lanes_in in enumerate(incoming):
        h_in = net.lane(lanes_in[0]).path.end_pose[2]
        for m, lanes_out in enumerate(outgoing):
            if m == k:
                continue
            h_out = net.lane(lanes_out[0]).path.start_pose[2]
            turn = classify_turn(h_in, h_out)
            if turn == "right":
                made.append(connect(net, lanes_in[0], lanes_out[0], junction, speed_limit))
            elif turn == "left":
                made.append(connect(net, lanes_in[-1], lanes_out[-1], junction, speed_limit))
            elif turn == "straight":
                for i in range(min(len(lanes_in), len(lanes_out))):
                    made.append(connect(net, lanes_in[i], lanes_out[i], junction, speed_limit * 1.5))
    return made


def lanes_through_polygon(net: RoadNetwork, polygon: np.ndarray, step: float = 0.5) -> tuple[str, ...]:
    """Lanes whose centre line passes through ``polygon`` (convex, counter-clockwise)."""
    out = []
    for lane in net.lanes.values():
        pts = lane.path.sample(step)[:, :2]
        if np.any(points_in_convex_polygon(pts, polygon)):
            out.append(lane.id)
    return tuple(sorted(out))


def points_in_convex_polygon(pts: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Vectorised test for a convex counter-clockwise polygon."""
    pts = np.atleast_2d(pts)
    a = polygon
    b = np.roll(polygon, -1, axis=0)
    cross = (b[:, 0] - a[:, 0]) * (pts[:, None, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (pts[:, None, 0] - a[:, 0])
    return np.all(cross >= -1e-9, axis=1)


def rect(cx: float, cy: float, length: float, width: float, yaw: float = 0.0) -> np.ndarray:
    """Counter-clockwise corners of a rectangle centred at (cx, cy), long side along ``yaw``."""
    c, s = np.cos(yaw), np.sin(yaw)
    hx, hy = length / 2, width / 2
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return local @ np.array([[c, s], [-s, c]]) + np.array([cx, cy])


def line_path(start, end, name) -> Path:
    return Path.line(start, end, name)
