"""The road of the fast simulation: lane geometry as floats, a per-frame neighbour index, a cheap collision pass.

``Road.neighbour_vehicles`` is a third of a highway-env step: every call projects every other vehicle on the
lane (``local_coordinates``, ``on_lane``) and an IDM/MOBIL vehicle calls it two to six times per frame.
:class:`FastRoad` answers from a per-lane table of the vehicles on that lane, sorted by longitudinal
coordinate, built at most once per lane and frame (during ``Road.act``, when no vehicle moves) and answered by
bisection, with highway-env's exact tie-breaking. Outside ``act`` the table is rebuilt at each call, so the
answer always reflects the current positions.

Lane coordinates are only computed here for :class:`~highway_env.road.lane.StraightLane` lanes along the x
axis (``direction == (1, 0)``: every highway lane), where ``np.dot(position - start, direction)`` is exactly
``x - start_x`` and the lateral coordinate exactly ``y - start_y``. :func:`lane_geometry` is ``None`` for any
other lane, and the callers then use highway-env's own code.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from typing import NamedTuple

from highway_env.road.lane import StraightLane
from highway_env.road.road import Road
from highway_env.vehicle.objects import Landmark, RoadObject

from irl_gym.highway.fastsim.numerics import scalar_ops

_norm2, wrap_to_pi = scalar_ops().norm2, scalar_ops().wrap_to_pi

FAST_TYPES: set[type] = set()
"""Registry of the fast vehicle classes (:mod:`irl_gym.highway.fastsim.vehicles` adds its own)."""
_STOCK_HANDLE_COLLISIONS = RoadObject.handle_collisions
_STOCK_IS_COLLIDING = RoadObject._is_colliding


class LaneGeometry(NamedTuple):
    """A straight x-aligned lane as floats (stored on the lane as ``lane._fs``).

    Attributes:
        sx: x of the lane start [m].
        sy: y of the lane start [m] (the lane centre line).
        length: lane length [m].
        heading: lane heading [rad] (0).
        width: lane width [m].
        vehicle_length: ``lane.VEHICLE_LENGTH`` [m] (the on-lane margin beyond both ends).
        forbidden: lane changes onto it are forbidden.
    """

    sx: float
    sy: float
    length: float
    heading: float
    width: float
    vehicle_length: float
    forbidden: bool


def lane_geometry(lane) -> LaneGeometry | None:
    """The :class:`LaneGeometry` of a lane, or ``None`` unless it is a plain x-aligned ``StraightLane``."""
    if type(lane) is not StraightLane:
        return None
    d, lat = lane.direction.tolist(), lane.direction_lateral.tolist()
    if d != [1.0, 0.0] or lat != [0.0, 1.0] or lane.start.shape != (2,):
        return None
    sx, sy = (float(c) for c in lane.start)
    return LaneGeometry(sx, sy, float(lane.length), float(lane.heading), float(lane.width),
                        float(lane.VEHICLE_LENGTH), bool(lane.forbidden))


def attach_geometry(network) -> list[tuple] | None:
    """Store each lane's :class:`LaneGeometry` as ``lane._fs``; return ``[(lane_index, lane, geometry)]`` in
    the order ``get_closest_lane_index`` scans them, or ``None`` (nothing stored) if a lane is not eligible,
    the headings differ, or there is no lane."""
    lanes = [((_from, _to, _id), lane) for _from, to_dict in network.graph.items()
             for _to, lanes_ in to_dict.items() for _id, lane in enumerate(lanes_)]
    geos = [lane_geometry(lane) for _, lane in lanes]
    if not lanes or any(g is None for g in geos) or len({g.heading for g in geos}) != 1:
        return None
    for (_, lane), g in zip(lanes, geos):
        lane._fs = g
    return [(index, lane, g) for (index, lane), g in zip(lanes, geos)]


def closest_lane(lanes: list[tuple], x: float, y: float, heading: float) -> tuple:
    """``RoadNetwork.get_closest_lane_index`` and its lane for a position ``(x, y)`` [m] and heading [rad].

    Args:
        lanes: :func:`attach_geometry`'s list (all lanes share one heading).

    Returns:
        ``(lane_index, lane)``: the first lane of least ``distance_with_heading`` (NaN first, as ``np.argmin``).
    """
    angle = abs(wrap_to_pi(heading - lanes[0][2].heading))
    best = None
    for entry in lanes:
        g = entry[2]
        s = x - g.sx
        d = abs(y - g.sy) + max(s - g.length, 0) + max(0 - s, 0) + angle
        if d != d:
            return entry[0], entry[1]
        if best is None or d < best_d:
            best, best_d = entry, d
    return best[0], best[1]


def _lane_table(road: Road, g: LaneGeometry) -> tuple[list[float], list[tuple]]:
    """The vehicles and objects on a lane (``on_lane(margin=1)``) as sorted keys and ``(s, order, object)``."""
    half, lo, hi = g.width / 2 + 1, -g.vehicle_length, g.length + g.vehicle_length
    entries = []
    for i, v in enumerate(road.vehicles + road.objects):
        if type(v) not in FAST_TYPES and isinstance(v, Landmark):
            continue
        x, y = v.position.tolist()
        s = x - g.sx
        if abs(y - g.sy) <= half and lo <= s < hi:
            entries.append((s, i, v))
    entries.sort()  # (s, order) is unique: objects are never compared
    return [e[0] for e in entries], entries


def _front_rear(keys: list[float], entries: list[tuple], s: float, vehicle) -> tuple:
    """``neighbour_vehicles``' answer from a sorted lane table: the nearest at ``s_v >= s`` (the last listed of
    equals) and the nearest at ``s_v < s`` (the first listed of equals), ``vehicle`` itself excluded."""
    n, j = len(keys), bisect_left(keys, s)
    front = rear = None
    k = j
    while k < n and entries[k][2] is vehicle:
        k += 1
    if k < n:
        s_front, front = keys[k], entries[k][2]
        k += 1
        while k < n and keys[k] == s_front:
            if entries[k][2] is not vehicle:
                front = entries[k][2]
            k += 1
    k = j - 1
    while k >= 0 and entries[k][2] is vehicle:
        k -= 1
    if k >= 0:
        s_rear = keys[k]
        while k > 0 and keys[k - 1] == s_rear:
            k -= 1
        while entries[k][2] is vehicle:
            k += 1
        rear = entries[k][2]
    return front, rear


class FastRoad(Road):
    """``Road`` with a per-frame neighbour index and a collision pass that skips pairs too far apart to touch.

    Attributes set by :func:`irl_gym.highway.fastsim.speed_up_scene`: ``_fs_lanes`` (:func:`attach_geometry`'s
    list) and ``_fs_frame`` (the per-lane tables of the frame being decided, ``None`` outside ``act``).
    """

    def act(self) -> None:
        """``Road.act``, with the lane tables cached while the vehicles decide (none moves in ``act``)."""
        self._fs_frame = {} if all(type(v) in FAST_TYPES for v in self.vehicles) else None
        try:
            for vehicle in self.vehicles:
                vehicle.act()
        finally:
            self._fs_frame = None

    def neighbour_vehicles(self, vehicle, lane_index=None) -> tuple:
        """``Road.neighbour_vehicles`` (same answer, same ties) from the sorted lane table."""
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        if self.neighbour_vehicles_connected_lanes:
            return super().neighbour_vehicles(vehicle, lane_index)
        lane = self.network.get_lane(lane_index)
        g = getattr(lane, "_fs", None)
        if g is None:
            return super().neighbour_vehicles(vehicle, lane_index)
        frame = self._fs_frame
        table = None if frame is None else frame.get(lane_index)
        if table is None:
            table = _lane_table(self, g)
            if frame is not None:
                frame[lane_index] = table
        s = vehicle.position.tolist()[0] - g.sx
        if s != s:
            return None, None
        return _front_rear(table[0], table[1], s, vehicle)

    def step(self, dt: float) -> None:
        """``Road.step``: the same vehicle steps and ``handle_collisions`` calls in the same order, except for
        calls that provably change nothing (see :func:`collision_pairs`)."""
        vehicles, objects = self.vehicles, self.objects
        for vehicle in vehicles:
            vehicle.step(dt)
        pairs = collision_pairs(vehicles, dt) if not objects else None
        if pairs is None:
            for i, vehicle in enumerate(vehicles):
                for other in vehicles[i + 1:]:
                    _collide(vehicle, other, dt)
                for other in objects:
                    _collide(vehicle, other, dt)
            return
        for i, j in pairs:
            _collide(vehicles[i], vehicles[j], dt)


def collision_pairs(vehicles: list, dt: float) -> list[tuple[int, int]] | None:
    """The pairs ``(i, j)``, ``i < j``, in ``Road.step``'s order, whose ``handle_collisions`` may have an effect;
    ``None`` where highway-env's loop over all pairs must run (a vehicle with its own collision code, a NaN).

    Left out: pairs where neither vehicle checks collisions (``handle_collisions`` returns at once), and pairs
    further apart along x than any collision threshold ``(diagonal_a + diagonal_b) / 2 + speed_a * dt`` [m]:
    ``_is_colliding``'s norm is at least ``|dx|`` (``sqrt(fl(dx²) + fl(dy²)) >= sqrt(fl(dx²)) = |dx|`` in
    IEEE arithmetic), so its pre-check returns "no contact" for them. Which pairs have an effect does not
    depend on the others' effects (those only set ``impact`` and ``crashed``), so the order is kept.
    """
    if not all(type(v).handle_collisions is _STOCK_HANDLE_COLLISIONS for v in vehicles):
        return None
    n = len(vehicles)
    xs = [v.position.tolist()[0] for v in vehicles]
    checks = [v.check_collisions for v in vehicles]
    if n < 2:
        return []
    reach = max(v.diagonal for v in vehicles) + max(max(v.speed for v in vehicles), 0.0) * dt
    reach = reach * (1 + 1e-9) + 1e-9  # a bound on every computed threshold
    if not (math.isfinite(reach) and all(math.isfinite(x) for x in xs)):
        return None
    order = sorted(range(n), key=xs.__getitem__)
    pairs = []
    for a, i in enumerate(order):
        xi = xs[i]
        for b in range(a + 1, n):
            j = order[b]
            if xs[j] - xi > reach:
                break
            if checks[i] or checks[j]:
                pairs.append((i, j) if i < j else (j, i))
    pairs.sort()
    return pairs


def _collide(a, b, dt: float) -> None:
    """``a.handle_collisions(b, dt)``, skipped where it provably changes nothing."""
    ta = type(a)
    if ta.handle_collisions is not _STOCK_HANDLE_COLLISIONS or ta._is_colliding is not _STOCK_IS_COLLIDING:
        a.handle_collisions(b, dt)
        return
    if b is a or not (a.check_collisions or b.check_collisions) or not (a.collidable and b.collidable):
        return
    ax, ay = a.position.tolist()
    bx, by = b.position.tolist()
    dx, dy = bx - ax, by - ay
    if _norm2(dx, dy) > (a.diagonal + b.diagonal) / 2 + a.speed * dt:
        return  # _is_colliding returns (False, False, 0): no impact, no crash, no hit
    a.handle_collisions(b, dt)
