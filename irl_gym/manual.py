"""Human demonstrations: a policy that reads the keyboard (through pygame), one decision per env step.

:class:`KeyboardPolicy` is a ``policy(obs, env) -> action`` for :func:`irl_gym.episodes.run_episode`: at every
step it listens for up to ``step_timeout_s`` seconds; the first mapped key pressed in that window is the
action (returned at once), else a mapped key still held down at its end, else ``default_action``. The action
it returns is the one the env executes, so :class:`wrappers.RecordDemonstrations` records exactly what the
person chose.

highway-env: its own ``manual_control`` option is not used. With ``manual_control=True`` highway-env's
``EventHandler`` applies the arrow keys to the ego vehicle and ignores the action passed to ``step``, so a
recorder would store the wrong (ignored) action. Here the env keeps ``manual_control=False`` (a ``True`` is
refused, see :func:`check_agent_controls`) and the keys are translated into the ``DiscreteMetaAction``
index, which the env then executes. The keys are highway-env's own (the road runs left to right on screen,
so the left lane is up): ``up`` LANE_LEFT, ``down`` LANE_RIGHT, ``right`` FASTER, ``left`` SLOWER, no key
IDLE (:data:`HIGHWAY_META_ACTION_KEYS`). highway-env's viewer also hands every key event it sees to that
``EventHandler`` (which acts on the vehicle even with ``manual_control=False``), so key events are blocked
from pygame's queue except while the policy listens (``block_during_step``): a key pressed while the env
steps is dropped rather than applied behind the recorder's back.

Other envs: a Discrete action space gets a default key map (:func:`default_key_map`), or pass ``key_map``
(pygame key codes such as ``pygame.K_LEFT`` or key names such as ``"left"``, mapped to actions).

Esc, or closing the window, raises :class:`ManualStop` (:func:`irl_gym.recording.record_demos` then ends the
recording; the episode in progress is kept as truncated).

Example (interactive: a window opens; press the arrow keys):
    >>> import gymnasium as gym
    >>> from irl_gym.episodes import run_episode
    >>> env = gym.make("CartPole-v1", render_mode="human")
    >>> run_episode(env, KeyboardPolicy(), seed=0)  # doctest: +SKIP
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

HIGHWAY_META_ACTION_KEYS: dict[str, str] = {"up": "LANE_LEFT", "down": "LANE_RIGHT", "right": "FASTER", "left": "SLOWER"}
"""highway-env's keys (as its ``EventHandler`` maps them) by the ``DiscreteMetaAction`` they choose."""

HIGHWAY_KEYS: dict[str, int] = {"up": 0, "down": 2, "right": 3, "left": 4}
"""The keys as ``DiscreteMetaAction`` indices with both lateral and longitudinal actions (0 LANE_LEFT,
1 IDLE, 2 LANE_RIGHT, 3 FASTER, 4 SLOWER); no key is :data:`HIGHWAY_DEFAULT_ACTION`."""

HIGHWAY_DEFAULT_ACTION = 1
"""IDLE: the ``DiscreteMetaAction`` taken when no key is pressed."""

STOP_KEYS = ("escape",)
"""Keys that end a manual recording (:class:`ManualStop`)."""

DEFAULT_STEP_TIMEOUT_S = 1.0
"""Seconds a step listens for a key when the env names no decision period."""

WINDOW_SIZE = (480, 60)
"""Size of the window opened for the keyboard when the env renders into none (``render_mode`` not "human")."""


class ManualStop(Exception):
    """The person ended the recording (Esc, or closed the window)."""


def check_agent_controls(env: gym.Env) -> None:
    """Refuse an env that ignores the agent's action (highway-env with ``manual_control=True``).

    Args:
        env: the env the keyboard policy will drive.

    Raises:
        ValueError: the env's ``config["manual_control"]`` is true: highway-env then drives the ego vehicle
            from the keys itself and the action passed to ``step`` (the one recorded) is ignored.

    Example:
        >>> import gymnasium as gym
        >>> check_agent_controls(gym.make("CartPole-v1"))  # no config: nothing to refuse
    """
    config = getattr(env.unwrapped, "config", None)
    if isinstance(config, Mapping) and config.get("manual_control"):
        raise ValueError(
            f"env {getattr(env.spec, 'id', env)!r} has config manual_control=True: highway-env then ignores the "
            "action passed to step(), so the recorded action would not be the executed one. Make it with "
            "manual_control=False (the default); KeyboardPolicy turns the keys into the action itself"
        )


def default_key_map(env: gym.Env) -> tuple[dict[str, Any], Any]:
    """The key map (key name -> action) and the no-key action for ``env``.

    - highway-env's ``DiscreteMetaAction`` (found through ``env.unwrapped.action_type.actions_indexes``, so
      configs without lateral or longitudinal actions get the right indices): :data:`HIGHWAY_META_ACTION_KEYS`,
      no key IDLE;
    - ``Discrete(2)`` (e.g. CartPole: push left / right): ``left``, ``right``; no key: the first action;
    - ``Discrete(3)`` (e.g. MountainCar, Acrobot: left, none, right): ``left``, ``right``; no key: the middle;
    - any ``Discrete(n)`` with ``n <= 10`` also: the digit keys ``0``... for the actions in order.

    Args:
        env: the env (its ``action_space``, and ``unwrapped.action_type`` if it has one).

    Returns:
        ``(key_map, default_action)``.

    Raises:
        ValueError: an action space with no default keys (pass ``key_map`` to :class:`KeyboardPolicy`).

    Example:
        >>> import gymnasium as gym
        >>> default_key_map(gym.make("CartPole-v1"))
        ({'left': 0, 'right': 1, '0': 0, '1': 1}, 0)
    """
    indexes = getattr(getattr(env.unwrapped, "action_type", None), "actions_indexes", None)
    if isinstance(indexes, Mapping) and "IDLE" in indexes:
        keys = {key: int(indexes[name]) for key, name in HIGHWAY_META_ACTION_KEYS.items() if name in indexes}
        return keys, int(indexes["IDLE"])
    space = env.action_space
    if isinstance(space, gym.spaces.Discrete) and int(space.n) <= 10:
        start, n = int(space.start), int(space.n)
        keys: dict[str, Any] = {}
        default = start
        if n == 2:
            keys = {"left": start, "right": start + 1}
        elif n == 3:
            keys, default = {"left": start, "right": start + 2}, start + 1
        keys.update({str(i): start + i for i in range(n)})
        return keys, default
    raise ValueError(
        f"no default keys for the action space {space}: pass key_map={{key: action, ...}} (pygame key codes or "
        "names such as 'left') and default_action to KeyboardPolicy"
    )


def step_period_s(env: gym.Env) -> float:
    """The env's decision period in seconds: ``1 / config["policy_frequency"]`` (highway-env), else
    ``1 / metadata["render_fps"]``, else :data:`DEFAULT_STEP_TIMEOUT_S`.

    Example:
        >>> import gymnasium as gym
        >>> step_period_s(gym.make("CartPole-v1"))  # 50 frames per second
        0.02
    """
    config = getattr(env.unwrapped, "config", None)
    if isinstance(config, Mapping) and config.get("policy_frequency"):
        return 1.0 / float(config["policy_frequency"])
    fps = (getattr(env, "metadata", None) or {}).get("render_fps")
    return 1.0 / float(fps) if fps else DEFAULT_STEP_TIMEOUT_S


class KeyboardPolicy:
    """A person choosing each action with the keyboard (see the module docstring).

    Constructing one initialises pygame's video system and, with ``block_during_step``, keeps key events off
    pygame's queue until the policy listens. The key map is resolved against the env at the first step (the
    env the policy is called with), so one policy can be made before its env.

    Args:
        key_map: key -> action; a key is a pygame key code (``pygame.K_LEFT``) or a key name
            (``"left"``, ``"a"``, ``"1"``; see ``pygame.key.key_code``). ``None``: :func:`default_key_map`.
        default_action: the action when no key is pressed (``None``: the default map's, or with a
            ``key_map`` the first action of a Discrete space).
        step_timeout_s: seconds each step listens for a key (``None``: :func:`step_period_s`, highway-env's
            policy period); the step returns as soon as a mapped key is pressed.
        repeat_held: when no key was pressed in the window, a mapped key held down at its end is the action
            (hold a key to repeat it once per step).
        block_during_step: block key events outside the listening window (see the module docstring).
        stop_keys: keys that raise :class:`ManualStop`.

    Raises:
        RuntimeError: pygame cannot open a video system (no display: run where a window can open).
    """

    def __init__(self, key_map: Mapping[int | str, Any] | None = None, *, default_action: Any = None,
                 step_timeout_s: float | None = None, repeat_held: bool = True, block_during_step: bool = True,
                 stop_keys: tuple[int | str, ...] = STOP_KEYS):
        if step_timeout_s is not None and not float(step_timeout_s) >= 0.0:
            raise ValueError(f"step_timeout_s must be >= 0 seconds or None, got {step_timeout_s!r}")
        if key_map is not None and (not isinstance(key_map, Mapping) or not key_map):
            raise ValueError(f"key_map must be a non-empty mapping {{key: action}}, got {key_map!r}")
        self._pygame = _init_pygame()
        self.key_map = None if key_map is None else dict(key_map)
        self.default_action = default_action
        self.step_timeout_s = None if step_timeout_s is None else float(step_timeout_s)
        self.repeat_held = bool(repeat_held)
        self.block_during_step = bool(block_during_step)
        self.stop_codes = frozenset(self._code(k, "stop_keys") for k in stop_keys)
        self.codes: dict[int, Any] | None = None  # key code -> action, once resolved against an env
        self.default: Any = None
        self.timeout_s: float | None = None
        self._env_id: int | None = None
        if self.key_map is not None:  # key names are checked now, the actions against the env's space later
            for k in self.key_map:
                self._code(k, "key_map")
        self._block()

    # ------------------------------------------------------------------ setup
    def _code(self, key: int | str, what: str) -> int:
        pg = self._pygame
        if isinstance(key, bool) or not isinstance(key, (int, str)):
            raise ValueError(f"{what}: key {key!r} is neither a pygame key code nor a key name")
        if isinstance(key, int):
            return key
        try:
            return int(pg.key.key_code(key))
        except ValueError:
            raise ValueError(f"{what}: unknown key name {key!r} (names as pygame.key.name gives them, "
                             "e.g. 'left', 'up', 'space', 'a', '1')") from None

    def _resolve(self, env: gym.Env) -> None:
        if self.codes is not None and self._env_id == id(env):
            return
        check_agent_controls(env)
        if self.key_map is None:
            key_map, default = default_key_map(env)
        else:
            key_map = self.key_map
            space = env.action_space
            default = int(space.start) if isinstance(space, gym.spaces.Discrete) else None
        if self.default_action is not None:
            default = self.default_action
        space = env.action_space
        for key, action in key_map.items():
            if not space.contains(_as_action(space, action)):
                raise ValueError(f"key_map: key {key!r} maps to {action!r}, not an action of {space}")
        if default is None or not space.contains(_as_action(space, default)):
            raise ValueError(f"default_action {default!r} is not an action of {space}: pass default_action=")
        self.codes = {self._code(k, "key_map"): _as_action(space, a) for k, a in key_map.items()}
        self.default = _as_action(space, default)
        self.timeout_s = self.step_timeout_s if self.step_timeout_s is not None else step_period_s(env)
        self._env_id = id(env)

    def _block(self) -> None:
        if self.block_during_step:
            pg = self._pygame
            pg.event.set_blocked([pg.KEYDOWN, pg.KEYUP])

    def _allow(self) -> None:
        pg = self._pygame
        pg.event.set_allowed([pg.KEYDOWN, pg.KEYUP])

    # ------------------------------------------------------------------ policy
    def reset(self, seed: int | None = None) -> None:
        """Start of an episode: key events stay blocked until the first step listens (``seed`` is unused)."""
        self._block()

    def __call__(self, obs: Any, env: gym.Env | None = None) -> Any:
        """Listen for a key and return its action (see the class docstring).

        Args:
            obs: the observation (unused: the person sees the rendered env).
            env: the env being driven (its action space and decision period resolve the key map).

        Raises:
            ManualStop: Esc (a stop key) was pressed or the window was closed.
            ValueError: no ``env``, or a key map whose actions are not in the env's action space.
        """
        if env is None:
            raise ValueError("KeyboardPolicy needs the env: call it as policy(obs, env) (run_episode does)")
        self._resolve(env)
        pg = self._pygame
        if not pg.display.get_init():  # the env shut pygame's display down (highway-env does on a closed window)
            raise ManualStop("the window was closed")
        if pg.display.get_surface() is None:  # the env renders into no window: open one for the keyboard
            pg.display.set_mode(WINDOW_SIZE)
            pg.display.set_caption("irl-gym: keyboard control (Esc stops)")
        self._allow()
        try:
            deadline = time.monotonic() + float(self.timeout_s or 0.0)
            while True:
                for event in pg.event.get():
                    if event.type == pg.QUIT:
                        raise ManualStop("the window was closed")
                    if event.type == pg.KEYDOWN:
                        if event.key in self.stop_codes:
                            raise ManualStop(f"stop key {pg.key.name(event.key)!r} pressed")
                        if event.key in self.codes:
                            return self.codes[event.key]
                if time.monotonic() >= deadline:
                    break
                pg.time.wait(5)
            if self.repeat_held:
                pressed = pg.key.get_pressed()
                for code, action in self.codes.items():
                    if pressed[code]:
                        return action
            return self.default
        finally:
            self._block()

    def close(self) -> None:
        """Let key events through pygame's queue again."""
        if self._pygame.display.get_init():
            self._allow()


def _as_action(space: gym.Space, action: Any) -> Any:
    """A Discrete action as a Python int, a Box action as an array of the space's dtype; others unchanged."""
    try:
        if isinstance(space, gym.spaces.Discrete) and not isinstance(action, bool):
            return int(action)
        if isinstance(space, gym.spaces.Box):
            return np.asarray(action, dtype=space.dtype)
    except (TypeError, ValueError):
        pass
    return action


def _init_pygame():
    import pygame  # lazy: heavy dependency (SDL), only for keyboard control

    if not pygame.display.get_init():
        try:
            pygame.display.init()
        except pygame.error as e:
            raise RuntimeError(
                f"keyboard control needs a display, and pygame could not open one ({e}); run where a window "
                "can open (headless tests set SDL_VIDEODRIVER=dummy)"
            ) from None
    return pygame
