"""Policies named by a short text spec, for any Gymnasium env: ``random``, an SB3 ``.zip``, or a Python callable.

:func:`load_policy_spec` turns a spec into a :class:`Policy`, a callable from one observation to one action
(plus an optional ``reset(seed)``):

=============================  ============================================================================
spec                           policy
=============================  ============================================================================
``random``                     uniform samples of ``env.action_space`` from a seeded generator
``path/to/model.zip``          a stable-baselines3 model, ``predict(obs, deterministic=True)``; the
                               algorithm is read from the zip's ``data`` file (its policy class), else PPO,
                               A2C, DQN, SAC and TD3 are tried in turn
``module:function``            ``function`` of an importable module (dotted attributes allowed)
``path/to/file.py:function``   ``function`` of a Python file, loaded by path
a directory                    an agent directory, opened by the ``agent_loader`` passed in (e.g.
                               :func:`irl_gym.agents.load_policy`)
=============================  ============================================================================

This module imports no environment package; stable-baselines3 (and so torch) is imported only when a
``.zip`` spec is loaded.

Example:
    >>> import gymnasium as gym
    >>> env = gym.make("CartPole-v1")
    >>> policy = load_policy_spec("random", env, seed=3)
    >>> obs, _ = env.reset(seed=0)
    >>> a = policy(obs)
    >>> policy.reset(3); bool(policy(obs) == a)
    True
"""

from __future__ import annotations

import copy
import hashlib
import importlib
import importlib.util
import inspect
import json
import os
import pathlib
import sys
import zipfile
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

ACCEPTED_SPECS = (
    "'random', an SB3 model 'path/to/model.zip', 'module:function', 'path/to/file.py:function', "
    "or an agent directory (with agent_loader)"
)
"""The spec forms :func:`load_policy_spec` accepts, as named in its error messages."""

SB3_ALGORITHMS = ("PPO", "A2C", "DQN", "SAC", "TD3")
"""Algorithms tried, in this order, for a ``.zip`` whose policy class does not name one."""


@runtime_checkable
class Policy(Protocol):
    """One observation in, one action out (as ``env.step`` takes it).

    A policy may also define ``reset(seed: int | None) -> None``, called at the start of an episode; with an
    int seed a stochastic policy then repeats its actions exactly. Every policy made here has one.
    """

    def __call__(self, obs: Any) -> Any: ...


def _plain_action(action: Any) -> Any:
    """A 0-d array (a Discrete action from SB3) as a Python scalar; other actions unchanged."""
    if isinstance(action, np.ndarray) and action.ndim == 0:
        return action.item()
    return action


@dataclass(frozen=True)
class RandomPolicy:
    """Uniform samples of an action space, ignoring the observation.

    Samples come from a private copy of ``action_space`` (the env's own space and its generator are not
    touched), seeded with ``seed``; ``reset(seed)`` with the same int repeats the same actions.

    Attributes:
        action_space: the space sampled.
        seed: the initial seed (``None``: unseeded, not reproducible).
    """

    action_space: gym.Space
    seed: int | None = 0
    _space: gym.Space = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_space", copy.deepcopy(self.action_space))
        self._space.seed(None if self.seed is None else int(self.seed))

    def reset(self, seed: int | None = None) -> None:
        """Reseed with an int (``None`` keeps the current stream, as ``env.reset(seed=None)`` does)."""
        if seed is not None:
            self._space.seed(int(seed))

    def __call__(self, obs: Any) -> Any:
        return self._space.sample()


@dataclass(frozen=True)
class SB3Policy:
    """A loaded stable-baselines3 model acting deterministically.

    Attributes:
        model: the SB3 algorithm instance (``model.predict(obs, deterministic=True)``).
        algorithm: its class name (``"PPO"``, ``"DQN"``, ...).
        path: the ``.zip`` it was loaded from.
    """

    model: Any
    algorithm: str
    path: pathlib.Path

    def __call__(self, obs: Any) -> Any:
        action, _ = self.model.predict(obs, deterministic=True)
        return _plain_action(action)

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset: the model acts deterministically."""


@dataclass(frozen=True)
class CallablePolicy:
    """A Python callable used as a policy.

    Attributes:
        fn: the callable; called ``fn(obs)``, or ``fn(obs, env)`` when ``env`` is set.
        spec: the spec it was loaded from (for messages).
        env: passed as the second argument for callables that read the env (irl-gym's scripted experts).
    """

    fn: Callable[..., Any]
    spec: str
    env: Any = None

    def __call__(self, obs: Any) -> Any:
        if self.env is not None:
            return _plain_action(self.fn(obs, self.env))
        return _plain_action(self.fn(obs))

    def reset(self, seed: int | None = None) -> None:
        """Forwarded to ``fn.reset(seed=...)`` when the callable has one."""
        if callable(getattr(self.fn, "reset", None)):
            self.fn.reset(seed=seed)


def _bad(spec: str, why: str) -> ValueError:
    return ValueError(f"policy spec {spec!r}: {why}. Accepted: {ACCEPTED_SPECS}")


def load_policy_spec(
    spec: str | os.PathLike,
    env: gym.Env,
    *,
    seed: int | None = 0,
    agent_loader: Callable[[str], Any] | None = None,
) -> Policy:
    """The policy a spec names (see the module docstring for the forms).

    Args:
        spec: ``"random"``, ``"path/to/model.zip"``, ``"module:function"``, ``"path/to/file.py:function"`` or
            an agent directory.
        env: the env the policy will act in: ``random`` samples its ``action_space``; an SB3 model must have
            been trained on its observation and action spaces.
        seed: the random policy's initial seed (reseed with ``policy.reset(seed)``).
        agent_loader: opens an agent directory (e.g. :func:`irl_gym.agents.load_policy`); what it returns is
            used through ``predict(obs, deterministic=True)`` if it has one, else called ``obj(obs, env)``
            (two positional parameters) or ``obj(obs)``.

    Returns:
        A :class:`Policy` (:class:`RandomPolicy`, :class:`SB3Policy` or :class:`CallablePolicy`).

    Raises:
        ValueError: a spec of no accepted form, a missing file or module, a module or file without the
            function (or one that is not callable), a ``.zip`` no SB3 algorithm loads or trained on other
            spaces than ``env``'s, or a directory without ``agent_loader``.
    """
    text = os.fspath(spec)
    if not isinstance(text, str) or not text:
        raise _bad(str(text), "empty")
    if text == "random":
        return RandomPolicy(env.action_space, seed)
    path = pathlib.Path(text)
    if path.is_dir():
        if agent_loader is None:
            raise _bad(
                text, "is a directory; pass agent_loader= (e.g. irl_gym.agents.load_policy) to open agent directories"
            )
        return _wrap_agent(agent_loader(text), text, env)
    if text.endswith(".zip"):
        return _load_sb3(text, env)
    if ":" in text:
        target, _, name = text.rpartition(":")
        if not target or not name:
            raise _bad(text, "expected 'module:function' or 'path/to/file.py:function'")
        if target.endswith(".py") or "/" in target or os.sep in target:
            module = _module_from_file(text, pathlib.Path(target))
        else:
            module = _import_module(text, target)
        return CallablePolicy(_attribute(text, module, name), text)
    if path.exists():
        raise _bad(text, "is a file but neither a '.zip' model nor 'file.py:function'")
    raise _bad(text, "not a known form (and no such file or directory)")


def _wrap_agent(obj: Any, spec: str, env: gym.Env) -> Policy:
    if hasattr(obj, "predict"):
        return SB3Policy(obj, type(obj).__name__, pathlib.Path(spec))
    if not callable(obj):
        raise _bad(spec, f"agent_loader returned {type(obj).__name__}, which has no predict() and is not callable")
    try:
        params = [
            p for p in inspect.signature(obj).parameters.values()
            if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
        ]
    except (TypeError, ValueError):  # builtins without a signature: one observation
        params = []
    return CallablePolicy(obj, spec, env if len(params) >= 2 else None)


def _import_module(spec: str, name: str):
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as e:
        if e.name is not None and name.startswith(e.name):
            raise _bad(spec, f"no module named {name!r}") from None
        raise _bad(spec, f"importing {name!r} failed: {type(e).__name__}: {e}") from e
    except Exception as e:  # the module itself is broken
        raise _bad(spec, f"importing {name!r} failed: {type(e).__name__}: {e}") from e


def _module_from_file(spec: str, file: pathlib.Path):
    if not file.is_file():
        raise _bad(spec, f"no such file {str(file)!r}")
    if file.suffix != ".py":
        raise _bad(spec, f"{str(file)!r} is not a .py file")
    resolved = file.resolve()
    # One module per file (by absolute path), so loading the same file twice gives the same functions and a
    # file's own dataclasses or pickles find their module in sys.modules.
    mod_name = f"_irl_gym_policy_{resolved.stem}_{hashlib.sha1(str(resolved).encode()).hexdigest()[:12]}"
    if mod_name in sys.modules:
        return sys.modules[mod_name]
    loader_spec = importlib.util.spec_from_file_location(mod_name, resolved)
    if loader_spec is None or loader_spec.loader is None:
        raise _bad(spec, f"cannot load {str(file)!r} as a Python module")
    module = importlib.util.module_from_spec(loader_spec)
    sys.modules[mod_name] = module
    try:
        loader_spec.loader.exec_module(module)
    except Exception as e:
        del sys.modules[mod_name]
        raise _bad(spec, f"running {str(file)!r} failed: {type(e).__name__}: {e}") from e
    return module


def _attribute(spec: str, module, name: str) -> Callable[..., Any]:
    obj: Any = module
    for part in name.split("."):
        if not hasattr(obj, part):
            where = getattr(module, "__file__", None) or module.__name__
            raise _bad(spec, f"{where} has no attribute {name!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise _bad(spec, f"{name!r} is a {type(obj).__name__}, not a callable from an observation to an action")
    return obj


def _sb3_hint(data: dict) -> str | None:
    """The algorithm the zip's ``data`` names through its policy class's module (read as text, not unpickled)."""
    policy_class = data.get("policy_class")
    module = policy_class.get("__module__", "") if isinstance(policy_class, dict) else ""
    for algo in ("dqn", "sac", "td3"):
        if module == f"stable_baselines3.{algo}.policies":
            return algo.upper()
    if module == "stable_baselines3.common.policies":  # actor-critic: PPO's data has a clip range, A2C's not
        return "PPO" if "clip_range" in data else "A2C"
    return None


def _load_sb3(spec: str, env: gym.Env) -> SB3Policy:
    path = pathlib.Path(spec)
    if not path.is_file():
        raise _bad(spec, f"no such file {str(path)!r}")
    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
            data = json.loads(archive.read("data").decode()) if "data" in names else {}
    except zipfile.BadZipFile:
        raise _bad(spec, "not a zip archive (an SB3 model is saved as one)") from None
    except (ValueError, UnicodeDecodeError):
        data = {}  # an unreadable data file: let the algorithms try
    # stable-baselines3 pulls in torch (seconds to import, and not needed by the other spec forms): import it
    # here, only when a model is loaded.
    import stable_baselines3 as sb3
    from stable_baselines3.common.utils import check_for_correct_spaces

    hint = _sb3_hint(data)
    order = ([hint] if hint else []) + [a for a in SB3_ALGORITHMS if a != hint]
    errors = []
    for algo in order:
        try:
            model = getattr(sb3, algo).load(path, device="cpu")
        except Exception as e:  # a different algorithm's model, or not a model at all
            errors.append(f"{algo}: {type(e).__name__}: {str(e).splitlines()[0][:120] if str(e) else ''}")
            continue
        try:
            check_for_correct_spaces(env, model.observation_space, model.action_space)
        except ValueError as e:
            raise _bad(spec, f"{algo} model trained on other spaces than the env's: {e}") from None
        return SB3Policy(model, algo, path)
    raise _bad(spec, "no SB3 algorithm loads it (" + "; ".join(errors) + ")")
