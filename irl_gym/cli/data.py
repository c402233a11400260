"""``irl-gym record``, ``inspect``, ``metrics`` and ``bc``: demonstrations in, datasets and cloned policies out."""

from __future__ import annotations

import json
import pathlib
from typing import Optional

import typer
from rich.table import Table

from irl_gym import agents as generic_agents
from irl_gym import demos
from irl_gym.bc import BCConfig, train_bc
from irl_gym.cli.common import BACKEND_HELP, RAY_ADDRESS_HELP, Backend, Style, app, console, is_highway_env, parse_json_option, use_backend
from irl_gym.envspec import env_config_of as generic_env_config_of
from irl_gym.highway.agents import observation_of, save_bc_agent
from irl_gym.highway.cioc.learn import record_cioc_demos
from irl_gym.highway.env import highway_config
from irl_gym.highway.metrics import format_metrics_table, metrics_to_json, style_metrics
from irl_gym.highway.recording import record_style
from irl_gym.recording import record_demos
from irl_gym.trajectory.learn import env_config_of, env_id_of


@app.command()
def record(
    style: Style = typer.Option(Style.tailgating, help="highway-env: driving style of the scripted expert."),
    env: Optional[str] = typer.Option(None, "--env", help="Any Gymnasium env: a registered id (CartPole-v1), module:env-id or module:EnvClass. Without it, the highway style expert is recorded."),
    policy: str = typer.Option("random", help="With --env: random, an SB3 .zip, an irl-gym agent directory, module:function or path/to/file.py:function (one observation -> one action)."),
    manual: bool = typer.Option(False, "--manual", help="With --env: a person at the keyboard drives (human rendering; the executed action is recorded)."),
    env_kwargs: Optional[str] = typer.Option(None, help="With --env: keyword arguments of gymnasium.make, JSON object or file."),
    episodes: int = typer.Option(4, min=1, help="Number of episodes to record."),
    seed: int = typer.Option(0, help="Episode i is reset with seed SEED+i."),
    out: pathlib.Path = typer.Option(pathlib.Path("runs/demos"), help="Dataset directory to create (Minari format)."),
    max_steps: Optional[int] = typer.Option(None, min=1, help="With --env: end episodes after this many steps (as truncated)."),
    noise: float = typer.Option(0.0, min=0.0, max=1.0, help="highway: probability of a random (suboptimal) action per step."),
    workers: int = typer.Option(1, min=1, help="highway: parallel worker processes."),
    env_config: Optional[str] = typer.Option(None, help="highway-env config overrides: JSON object or JSON file."),
    video: Optional[pathlib.Path] = typer.Option(None, help="highway: write a GIF of the first episode here."),
    continuous: bool = typer.Option(False, "--continuous", help="highway: record continuous (acceleration, steering) sub-step scenes for --algo cioc instead of a Minari dataset."),
    backend: Optional[Backend] = typer.Option(None, help=BACKEND_HELP + " highway: the episodes run in parallel; --env records in this process."),
    ray_address: Optional[str] = typer.Option(None, help=RAY_ADDRESS_HELP),
):
    """Record demonstrations into a Minari dataset: any Gymnasium env (--env, --policy or --manual), or the
    scripted highway-env style experts (--style)."""
    use_backend(backend, ray_address)
    cfg = parse_json_option(env_config, "--env-config")
    if env is not None:
        kwargs = parse_json_option(env_kwargs, "--env-kwargs") or {}
        if is_highway_env(env) and "config" not in kwargs:  # irl-gym's shared highway action config
            kwargs["config"] = highway_config(cfg)
        path = record_demos(env, "manual" if manual else policy, episodes=episodes, seed=seed, out=out, env_kwargs=kwargs,
                            progress=True, max_steps=max_steps)
        console.print(f"[green]recorded[/] {episodes} episodes of {env} ({'manual' if manual else policy}) into {path}")
        return
    if continuous:
        paths = record_cioc_demos(style.value, range(seed, seed + episodes), out, config=cfg, noise=noise)
        console.print(f"[green]recorded[/] {len(paths)} continuous {style.value} scenes into {out}")
        return
    path = record_style(style.value, episodes=episodes, seed=seed, out=out, noise=noise, workers=workers,
                        env_config=cfg, video=video, progress=True)
    console.print(f"[green]recorded[/] {episodes} {style.value} episodes into {path}")
    if video:
        console.print(f"video: {video}")


@app.command()
def metrics(
    demos_dir: pathlib.Path = typer.Argument(..., help="A dataset recorded with highway measurements."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
):
    """Style metrics (speed, collisions, time behind/in front, lane changes, clearance, headway) of a dataset."""
    m = style_metrics(demos.load(demos_dir))
    if as_json:
        typer.echo(json.dumps(metrics_to_json(m), indent=2))
    else:
        console.print(format_metrics_table(m, title=str(demos_dir)))


@app.command()
def bc(
    demos_dir: pathlib.Path = typer.Argument(..., help="Any Minari dataset with Box/Discrete spaces."),
    out: pathlib.Path = typer.Option(..., help="Agent directory to write (policy.npz, agent.json)."),
    epochs: int = typer.Option(300, min=1, help="Maximum epochs (early stopping on held-out episodes)."),
    patience: int = typer.Option(15, min=1, help="Epochs without held-out improvement before stopping."),
    val_fraction: float = typer.Option(0.2, min=0.0, max=0.9, help="Fraction of episodes held out."),
    seed: int = typer.Option(0, help="Seed of the split, initialisation and minibatches."),
):
    """Behaviour cloning: a torch policy observation -> action, fitted to the recorded episodes."""
    d = demos.load(demos_dir)
    policy = train_bc(d, BCConfig(max_epochs=epochs, patience=patience, val_fraction=val_fraction, seed=seed), progress=True)
    if is_highway_env(env_id_of(d)) or env_id_of(d) is None:
        save_bc_agent(policy, out, env_config_of(d), observation_of(d))
    else:
        generic_agents.save_bc_agent(policy, out, generic_env_config_of(d))
    h = policy.history
    acc = h.val_accuracy[h.best_epoch] if h.val_accuracy else float("nan")
    console.print(f"[green]BC[/] best epoch {h.best_epoch} of {len(h.val_loss)}: held-out loss {h.val_loss[h.best_epoch]:.4f}, accuracy {acc:.3f} -> {out}")


@app.command()
def inspect(demos_dir: pathlib.Path = typer.Argument(..., help="Any Minari dataset (path or dataset id).")):
    """Summarise a Minari dataset: env, spaces, episodes, steps, features."""
    d = demos.load(demos_dir)
    t = Table(title=str(demos_dir), show_header=False)
    t.add_row("env", str(env_id_of(d) or "-"))
    t.add_row("episodes", str(len(d)))
    t.add_row("steps", str(sum(len(e) for e in d)))
    t.add_row("observation space", str(d.observation_space))
    t.add_row("action space", str(d.action_space))
    t.add_row("terminated / truncated", f"{sum(e.terminated for e in d)} / {sum(e.truncated for e in d)}")
    t.add_row("features", ", ".join(d.feature_names) or "-")
    console.print(t)
