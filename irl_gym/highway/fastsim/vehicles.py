"""Vehicles of the fast simulation: highway-env's IDM/MOBIL and MDP vehicles with their hot methods on floats.

:class:`FastIDMVehicle` and :class:`FastMDPVehicle` subclass ``IDMVehicle`` and ``MDPVehicle`` and replace the
methods a frame spends its time in (``act``, ``step``, ``on_state_update``, ``steering_control``,
``acceleration``, ``desired_gap``, ``lane_distance_to``, ``follow_road``) by the same arithmetic, operation for
operation and in the same order, on Python floats with :mod:`math` instead of numpy calls on scalars
(:mod:`irl_gym.highway.fastsim.numerics` checks that the two agree to the bit). Attributes keep highway-env's
types (``heading`` a ``np.float64``, ``speed`` a float, the ``action`` dict of floats after a step).

Each method falls back to highway-env's own code where its shortcut does not apply: a lane without
:class:`~irl_gym.highway.fastsim.road.LaneGeometry`, another vehicle of a type not in :data:`FAST_TYPES`, a
road without the fast lane list, or ``record_history``.
"""

from __future__ import annotations

import numpy as np
from highway_env.road.road import Road
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import RoadObject

from irl_gym.highway.fastsim.numerics import clip, not_zero, scalar_ops
from irl_gym.highway.fastsim.road import FAST_TYPES, closest_lane

_OPS = scalar_ops()
_sin, _cos, _tan, _atan, _asin, _sqrt = _OPS.sin, _OPS.cos, _OPS.tan, _OPS.atan, _OPS.asin, _OPS.sqrt
_power, _square, _dot2, wrap_to_pi = _OPS.power, _OPS.square, _OPS.dot2, _OPS.wrap_to_pi
_F64 = np.float64
_QUARTER_PI = np.pi / 4


class _FastVehicle:
    """Kinematics and lateral control on floats: methods that :func:`_fast_kinematics` copies into the classes
    below (not a base class: a mixin base would change the instance layout, and ``__class__`` could not be
    swapped on highway-env's vehicles)."""

    def lane_distance_to(self, other, lane=None) -> float:
        """``RoadObject.lane_distance_to``: signed distance to ``other`` along ``lane`` (default: own lane) [m]."""
        if not other:
            return np.nan
        if not lane:
            lane = self.lane
        g = getattr(lane, "_fs", None)
        if g is None:
            return RoadObject.lane_distance_to(self, other, lane)
        return (other.position.tolist()[0] - g.sx) - (self.position.tolist()[0] - g.sx)

    def follow_road(self) -> None:
        """``ControlledVehicle.follow_road``: past the end of the target lane, switch to the next one."""
        lane = self.road.network.get_lane(self.target_lane_index)
        g = getattr(lane, "_fs", None)
        if g is None:
            ControlledVehicle.follow_road(self)
        elif self.position.tolist()[0] - g.sx > g.length - g.vehicle_length / 2:  # lane.after_end
            self.target_lane_index = self.road.network.next_lane(
                self.target_lane_index, route=self.route, position=self.position, np_random=self.road.np_random)

    def steering_control(self, target_lane_index) -> float:
        """``ControlledVehicle.steering_control``: steering angle [rad] to follow the centre of a lane."""
        g = getattr(self.road.network.get_lane(target_lane_index), "_fs", None)
        if g is None:
            return ControlledVehicle.steering_control(self, target_lane_index)
        speed = self.speed
        lateral = self.position.tolist()[1] - g.sy
        lateral_speed_command = -self.KP_LATERAL * lateral
        heading_command = _asin(clip(lateral_speed_command / not_zero(speed), -1, 1))
        heading_ref = g.heading + clip(heading_command, -_QUARTER_PI, _QUARTER_PI)
        heading_rate_command = self.KP_HEADING * wrap_to_pi(heading_ref - float(self.heading))
        slip_angle = _asin(clip(self.LENGTH / 2 / not_zero(speed) * heading_rate_command, -1, 1))
        steering_angle = _atan(2 * _tan(slip_angle))
        return float(clip(steering_angle, -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE))

    def _controlled_act(self) -> None:
        """``ControlledVehicle.act()`` without a meta-action: follow the road, steer to the target lane, track
        the target speed."""
        self.follow_road()
        steering = self.steering_control(self.target_lane_index)
        acceleration = self.speed_control(self.target_speed)
        self.action = {"steering": clip(steering, -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE),
                       "acceleration": acceleration}

    def step(self, dt: float) -> None:
        """``Vehicle.step``: integrate the kinematic bicycle model over ``dt`` [s], then update the lane."""
        self.clip_actions()
        action = self.action
        beta = _atan(1 / 2 * _tan(action["steering"]))
        heading, speed = float(self.heading), self.speed
        position = self.position
        x, y = position.tolist()
        position[0] = x + speed * _cos(heading + beta) * dt
        position[1] = y + speed * _sin(heading + beta) * dt
        if self.impact is not None:
            self.position += self.impact
            self.crashed = True
            self.impact = None
        self.heading = _F64(heading + speed * _sin(beta) / (self.LENGTH / 2) * dt)
        self.speed += action["acceleration"] * dt
        self.on_state_update()

    def on_state_update(self) -> None:
        """``Vehicle.on_state_update``: the closest lane (position and heading) becomes the current lane."""
        road = self.road
        lanes = getattr(road, "_fs_lanes", None) if road else None
        if lanes is None or road.record_history:
            Vehicle.on_state_update(self)
            return
        x, y = self.position.tolist()
        self.lane_index, self.lane = closest_lane(lanes, x, y, float(self.heading))


def _fast_kinematics(cls: type) -> type:
    """Class decorator: the methods of :class:`_FastVehicle` override those ``cls`` inherits (not its own)."""
    for name, value in vars(_FastVehicle).items():
        if callable(value) and not name.startswith("__") and name not in vars(cls):
            setattr(cls, name, value)
    return cls


@_fast_kinematics
class FastMDPVehicle(MDPVehicle):
    """highway-env's ``MDPVehicle`` (the ego under ``DiscreteMetaAction``) with float kinematics and control."""

    def act(self, action=None) -> None:
        """``MDPVehicle.act``: a meta-action string, or ``None`` (keep the current targets)."""
        if action is None or action == "IDLE":
            self._controlled_act()
        else:
            MDPVehicle.act(self, action)


@_fast_kinematics
class FastIDMVehicle(IDMVehicle):
    """highway-env's ``IDMVehicle`` (the traffic) with float IDM, MOBIL inputs, kinematics and control."""

    def act(self, action=None) -> None:
        """``IDMVehicle.act``: MOBIL lane choice, lateral control, IDM acceleration (``action`` is ignored)."""
        if self.crashed:
            return
        self.follow_road()
        if self.enable_lane_change:
            self.change_lane_policy()
        steering = clip(self.steering_control(self.target_lane_index), -self.MAX_STEERING_ANGLE,
                        self.MAX_STEERING_ANGLE)
        front_vehicle, rear_vehicle = self.road.neighbour_vehicles(self, self.lane_index)
        acceleration = self.acceleration(ego_vehicle=self, front_vehicle=front_vehicle, rear_vehicle=rear_vehicle)
        if self.lane_index != self.target_lane_index:
            front_vehicle, rear_vehicle = self.road.neighbour_vehicles(self, self.target_lane_index)
            target_idm_acceleration = self.acceleration(
                ego_vehicle=self, front_vehicle=front_vehicle, rear_vehicle=rear_vehicle)
            acceleration = min(acceleration, target_idm_acceleration)
        self.action = {"steering": steering, "acceleration": clip(acceleration, -self.ACC_MAX, self.ACC_MAX)}

    def step(self, dt: float) -> None:
        """``IDMVehicle.step``: advance the lane-change timer, then the kinematics."""
        self.timer += dt
        _FastVehicle.step(self, dt)

    def acceleration(self, ego_vehicle, front_vehicle=None, rear_vehicle=None) -> float:
        """``IDMVehicle.acceleration``: the IDM command [m/s²] of ``ego_vehicle`` behind ``front_vehicle``, with
        this vehicle's parameters (``DELTA``, ``COMFORT_ACC_MAX``)."""
        if type(ego_vehicle) not in FAST_TYPES or (front_vehicle and type(front_vehicle) not in FAST_TYPES) \
                or (ego_vehicle.lane and getattr(ego_vehicle.lane, "_fs", None) is None):
            return IDMVehicle.acceleration(self, ego_vehicle, front_vehicle, rear_vehicle)
        lane = ego_vehicle.lane
        ego_target_speed = getattr(ego_vehicle, "target_speed", 0)
        if lane and lane.speed_limit is not None:
            ego_target_speed = clip(ego_target_speed, 0, lane.speed_limit)
        ratio = max(ego_vehicle.speed, 0) / abs(not_zero(ego_target_speed))
        acceleration = self.COMFORT_ACC_MAX * (1 - _power(ratio, self.DELTA))
        if front_vehicle:
            d = ego_vehicle.lane_distance_to(front_vehicle)
            gap_ratio = self.desired_gap(ego_vehicle, front_vehicle) / not_zero(d)
            acceleration -= self.COMFORT_ACC_MAX * _square(gap_ratio)
        return acceleration

    def desired_gap(self, ego_vehicle, front_vehicle=None, projected: bool = True) -> float:
        """``IDMVehicle.desired_gap``: the IDM's wanted distance [m] from ``ego_vehicle`` to ``front_vehicle``."""
        if not projected or type(ego_vehicle) not in FAST_TYPES or type(front_vehicle) not in FAST_TYPES:
            return IDMVehicle.desired_gap(self, ego_vehicle, front_vehicle, projected)
        d0, tau = self.DISTANCE_WANTED, self.TIME_WANTED
        ab = -self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN
        heading, speed = float(ego_vehicle.heading), ego_vehicle.speed
        c, s = _cos(heading), _sin(heading)
        front_heading, front_speed = float(front_vehicle.heading), front_vehicle.speed
        dvx = speed * c - front_speed * _cos(front_heading)
        dvy = speed * s - front_speed * _sin(front_heading)
        dv = _dot2(dvx, dvy, c, s)  # np.dot(ego.velocity - front.velocity, ego.direction)
        return d0 + speed * tau + speed * dv / (2 * _sqrt(ab))


FAST_TYPES.update({FastIDMVehicle, FastMDPVehicle})  # the classes whose state the fast methods read directly
FAST_OF = {IDMVehicle: FastIDMVehicle, MDPVehicle: FastMDPVehicle}
"""highway-env class -> its fast subclass (exact classes only: a subclass of them keeps its own code)."""


def speed_up_vehicles(road: Road) -> bool:
    """Swap every ``IDMVehicle``/``MDPVehicle`` of ``road`` for its fast class (in place, same object); returns
    whether all vehicles are now fast."""
    for v in road.vehicles:
        fast = FAST_OF.get(type(v))
        if fast is not None:
            v.__class__ = fast
    return all(type(v) in FAST_TYPES for v in road.vehicles)
