"""The highway-env domain: env config, scripted style experts, features and measurements, style metrics,
the planner, the CIOC highway scenes, SB3 training on highway, and the ``irl-gym run`` pipeline.

Importing this package imports highway-env (which registers ``highway-v0``, ``highway-fast-v0``, ...).
"""

import os as _os
import tempfile as _tempfile

if not _os.environ.get("XDG_RUNTIME_DIR"):  # headless machines: SDL (highway-env rendering) complains otherwise
    _runtime = _os.path.join(_tempfile.gettempdir(), f"irl-gym-runtime-{_os.getuid()}")
    _os.makedirs(_runtime, mode=0o700, exist_ok=True)
    _os.environ["XDG_RUNTIME_DIR"] = _runtime

from irl_gym.highway.env import ACTIONS, DEFAULT_CONFIG, ENV_ID, TARGET_SPEEDS, highway_config, make_highway_env  # noqa: E402

__all__ = ["ACTIONS", "DEFAULT_CONFIG", "ENV_ID", "TARGET_SPEEDS", "highway_config", "make_highway_env"]
