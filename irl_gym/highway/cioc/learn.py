"""File-level entry points for highway CIOC (what ``irl-gym record/learn --algo cioc`` call).

Layout of a demos directory: ``<style>_<seed>.npz`` scenes from :func:`record_cioc_demos`
(:func:`~irl_gym.highway.cioc.demos.save_scene`).
"""

from __future__ import annotations

import json
import pathlib
from typing import Sequence

from irl_gym.highway.cioc.demos import load_scene, record_scene, save_scene, scene_windows
from irl_gym.highway.cioc.fit import fit_highway, to_linear_reward
from irl_gym.highway.cioc.gp import GPHighwayReward, fit_highway_gp


def record_cioc_demos(
    style: str, seeds: Sequence[int], out, config: dict | None = None, noise: float = 0.0, max_steps: int | None = None
) -> list[pathlib.Path]:
    """Record one sub-step scene per seed of ``StyleExpert(style)`` into directory ``out``."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for seed in seeds:
        path = out / f"{style}_{int(seed)}.npz"
        save_scene(record_scene(style, int(seed), config=config, noise=noise, max_steps=max_steps), path)
        paths.append(path)
    return paths


def learn_cioc(
    demos_dir, reward_kind: str = "linear", out=None, *, style: str | None = None, horizon: int = 25, l2: float = 1e-3,
    gp_beta: float | str | None = "select",
) -> pathlib.Path:
    """Fit a highway CIOC reward to every scene in ``demos_dir`` (of ``style`` only, if given) and save it.

    Scenes are cut into demo windows of ``horizon`` sub-steps (0.2 s each); ``l2`` is the prior of
    :func:`~irl_gym.highway.cioc.fit.fit_highway`. ``gp_beta``: the GP's capacity
    (:func:`~irl_gym.highway.cioc.gp.fit_highway_gp`'s ``beta``): by default selected by
    leave-one-scene-out validation likelihood on these scenes (the table is in the ``.cioc.json``).

    Writes ``out`` (default ``demos_dir/cioc_reward.npz``): for ``"linear"`` an
    :class:`irl_gym.rewards.LinearReward`, for ``"gp"`` a
    :class:`~irl_gym.highway.cioc.gp.GPHighwayReward` (reward kind ``"cioc_gp"``; import
    ``irl_gym.highway.cioc.gp`` before ``load_reward``), both over ``SmoothHighwayFeatures``
    (feature-map kind ``"highway_smooth"``; import ``irl_gym.highway.cioc.features`` before
    ``make_feature_map`` rebuilds it); beside it ``<out>.cioc.json``, the
    :class:`~irl_gym.cioc.result.CIOCResult`.

    Raises:
        ValueError: unknown ``reward_kind``, no scenes, or ``demos_dir`` is a Minari dataset (named as such).
    """
    if reward_kind not in ("linear", "gp"):
        raise ValueError(f"reward_kind must be 'linear' or 'gp', got {reward_kind!r}")
    paths = sorted(pathlib.Path(demos_dir).glob("*.npz"))
    scenes = []
    for p in paths:
        try:
            scene = load_scene(p)
        except ValueError:  # another npz (e.g. a reward file) in the same directory
            continue
        if style is None or scene.style == style:
            scenes.append(scene)
    if not scenes:
        root = pathlib.Path(demos_dir)
        if (root / "data" / "metadata.json").exists() or (root / "metadata.json").exists():
            raise ValueError(
                f"{demos_dir} is a Minari dataset (irl-gym record): CIOC needs sub-step (acceleration, steering) scenes "
                "with the other cars' trajectories, which those 1 Hz meta-action datasets do not hold; record them with "
                "`irl-gym record --continuous` (record_cioc_demos)"
            )
        which = "" if style is None else f" of style {style!r}"
        raise ValueError(f"no CIOC highway scenes{which} (*.npz from record_cioc_demos) in {demos_dir}")
    per_scene = [scene_windows(s, horizon) for s in scenes]
    windows = [w for ws in per_scene for w in ws]
    groups = [k for k, ws in enumerate(per_scene) for _ in ws]
    out = pathlib.Path(demos_dir) / "cioc_reward.npz" if out is None else pathlib.Path(out)
    if reward_kind == "linear":
        result = fit_highway(windows, l2=l2)
        to_linear_reward(result).save(out)
    else:

        result = fit_highway_gp(windows, l2=l2, beta=gp_beta, groups=groups if len(scenes) > 1 else None)
        GPHighwayReward(result).save(out)
    out.with_suffix(".cioc.json").write_text(json.dumps(result.to_dict(), indent=1))
    return out
