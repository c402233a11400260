"""Read the ego vehicle's surroundings from highway-env's simulator state (shared by features, experts, metrics).

The Kinematics observation only lists cars ahead of (or at most two lengths behind) the ego vehicle, so
everything here reads ``env.unwrapped.road`` directly through ``road.neighbour_vehicles``, which projects
the ego onto any lane and returns the nearest car ahead and behind on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_RANGE_M = 200.0
"""Gaps and distances are capped here [m]: a value of 200 means "no car within 200 m" (or none at all)."""


@dataclass(frozen=True)
class LaneGaps:
    """The nearest car ahead and behind the ego on one lane.

    Attributes:
        front_gap: bumper-to-bumper distance to the car ahead [m], in [0, MAX_RANGE_M]; 0 when overlapping.
        front_speed: that car's speed along the lane [m/s]; the ego's own speed when there is none.
        rear_gap: bumper-to-bumper distance to the car behind [m], in [0, MAX_RANGE_M].
        rear_speed: that car's speed along the lane [m/s]; the ego's own speed when there is none.
        has_front: a car ahead exists on this lane within MAX_RANGE_M.
        has_rear: a car behind exists on this lane within MAX_RANGE_M.
    """

    front_gap: float
    front_speed: float
    rear_gap: float
    rear_speed: float
    has_front: bool
    has_rear: bool

    @property
    def min_gap(self) -> float:
        """Gap to the nearer of the two cars [m]."""
        return min(self.front_gap, self.rear_gap)


def forward_speed(vehicle) -> float:
    """Speed along the vehicle's lane [m/s] (``speed * cos(heading error)``)."""
    lane = vehicle.lane
    if lane is None:
        return float(vehicle.speed * np.cos(vehicle.heading))
    s = lane.local_coordinates(vehicle.position)[0]
    return float(vehicle.speed * np.cos(vehicle.heading - lane.heading_at(s)))


def lane_gaps(road, ego, lane_index) -> LaneGaps:
    """Nearest cars ahead/behind ``ego`` projected on lane ``lane_index`` (the ego's own or a side lane)."""
    lane = road.network.get_lane(lane_index)
    s_ego = lane.local_coordinates(ego.position)[0]
    heading = lane.heading_at(s_ego)
    direction = np.array([np.cos(heading), np.sin(heading)])
    v_ego = float(np.dot(ego.velocity, direction))
    front, rear = road.neighbour_vehicles(ego, lane_index)
    out = {}
    for name, other, sign in (("front", front, 1.0), ("rear", rear, -1.0)):
        if other is None:
            out[name] = (MAX_RANGE_M, v_ego, False)
            continue
        ds = sign * (lane.local_coordinates(other.position)[0] - s_ego)
        gap = ds - 0.5 * (ego.LENGTH + other.LENGTH)
        gap = float(np.clip(gap, 0.0, MAX_RANGE_M))
        speed = float(np.dot(other.velocity, direction))
        out[name] = (gap, speed, gap < MAX_RANGE_M)
    return LaneGaps(out["front"][0], out["front"][1], out["rear"][0], out["rear"][1], out["front"][2], out["rear"][2])


def side_lane_indices(road, lane_index) -> tuple[tuple | None, tuple | None]:
    """``(left, right)`` lane indices next to ``lane_index`` (left = lower id), ``None`` at the road edge."""
    _from, _to, _id = lane_index
    n_lanes = len(road.network.graph[_from][_to])
    left = (_from, _to, _id - 1) if _id > 0 else None
    right = (_from, _to, _id + 1) if _id < n_lanes - 1 else None
    return left, right


def lane_count(road, lane_index) -> int:
    """Number of parallel lanes on the ego's road segment."""
    _from, _to, _ = lane_index
    return len(road.network.graph[_from][_to])


def nearest_distance(road, ego) -> float:
    """Centre-to-centre distance to the nearest other vehicle [m], capped at MAX_RANGE_M."""
    others = [v.position for v in road.vehicles if v is not ego]
    if not others:
        return MAX_RANGE_M
    d = np.linalg.norm(np.asarray(others) - ego.position, axis=1).min()
    return float(min(d, MAX_RANGE_M))


def lateral_position(road, ego) -> float:
    """Ego's lateral offset from the centre of lane 0 (the leftmost lane) [m], positive towards the right."""
    _from, _to, _ = ego.lane_index
    return float(road.network.get_lane((_from, _to, 0)).local_coordinates(ego.position)[1])


@dataclass(frozen=True)
class LaneView:
    """All cars on one lane relative to the ego, split into alongside / clear ahead / clear behind.

    Attributes:
        ahead_gap: bumper gap to the first car entirely ahead of the ego [m] (MAX_RANGE_M if none).
        ahead_speed: its speed along the lane [m/s] (the ego's when none).
        behind_gap: bumper gap to the first car entirely behind the ego [m] (MAX_RANGE_M if none).
        behind_speed: its speed along the lane [m/s] (the ego's when none).
        alongside: some car overlaps the ego longitudinally on this lane.
    """

    ahead_gap: float
    ahead_speed: float
    behind_gap: float
    behind_speed: float
    alongside: bool

    @property
    def has_ahead(self) -> bool:
        return self.ahead_gap < MAX_RANGE_M

    @property
    def has_behind(self) -> bool:
        return self.behind_gap < MAX_RANGE_M


def lane_view(road, ego, lane_index) -> LaneView:
    """Cars on lane ``lane_index`` (within 1 m of its edges, as ``neighbour_vehicles`` counts them)."""
    lane = road.network.get_lane(lane_index)
    s_ego = lane.local_coordinates(ego.position)[0]
    heading = lane.heading_at(s_ego)
    direction = np.array([np.cos(heading), np.sin(heading)])
    v_ego = float(np.dot(ego.velocity, direction))
    ahead, behind, alongside = (MAX_RANGE_M, v_ego), (MAX_RANGE_M, v_ego), False
    for other in road.vehicles:
        if other is ego:
            continue
        s, lat = lane.local_coordinates(other.position)
        if not lane.on_lane(other.position, s, lat, margin=1):
            continue
        ds = s - s_ego
        gap = abs(ds) - 0.5 * (ego.LENGTH + other.LENGTH)
        if gap <= 0:
            alongside = True
        elif ds > 0 and gap < ahead[0]:
            ahead = (float(gap), float(np.dot(other.velocity, direction)))
        elif ds < 0 and gap < behind[0]:
            behind = (float(gap), float(np.dot(other.velocity, direction)))
    return LaneView(ahead[0], ahead[1], behind[0], behind[1], alongside)


def ego_signature(u) -> tuple[int, int]:
    """(lane index, target-speed index) of the ego vehicle of an unwrapped highway env."""
    ego = u.vehicle
    return int(ego.lane_index[2]), int(getattr(ego, "speed_index", 0))
