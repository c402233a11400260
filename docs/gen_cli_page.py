"""Generate ``cli.md`` (every ``irl-gym`` command and option) from the Typer app itself, at build time.

Run by mkdocs-gen-files: the page is read off the commands' parameters and help texts, so it cannot drift from
what ``irl-gym COMMAND --help`` prints.
"""

import mkdocs_gen_files
import typer.main

from irl_gym.cli import app

INTRO = """# Command line

`irl-gym --help` lists the commands; each has `--help`; this page is generated from them. `record`, `learn`,
`train`, `evaluate`, `bc` and `inspect` work on any Gymnasium env (see [Any Gymnasium env](domains/gymnasium.md));
`metrics`, `run` and `record --style` are the highway domain's (see [Highway driving styles](domains/highway.md)).
Environment variables: `IRL_GYM_CACHE` (the candidate cache of `learn`, default `~/.cache/irl-gym`) and
`IRL_GYM_DEBUG=1` (tracebacks instead of one-line errors, as `--debug`). A mistake on the command line prints one
line and exits with code 2.

"""

TYPICAL = """
## Typical invocations

| command | what it does |
|---|---|
| `irl-gym record --env ENV_ID --policy SPEC --episodes N --seed S --out DIR [--env-kwargs JSON] [--manual]` | record any Gymnasium env (SPEC: `random`, an SB3 `.zip`, an agent directory, `module:function`, `path/to/file.py:function`) |
| `irl-gym record --style {aggressive,evasive,tailgating} --episodes N --seed S --out DIR [--noise P] [--workers W] [--env-config JSON] [--video FILE.gif]` | record scripted highway-env experts |
| `irl-gym learn DEMOS_DIR --algo {maxent,mmp,cioc} --out REWARD_FILE [--reward {linear,neural}] [--rounds R] [--candidates K]` | learn a reward (any env; exact tabular for finite models) |
| `irl-gym train REWARD_FILE --algo {ppo,a2c,dqn,sac,td3} --steps N --out DIR [--env ENV_ID]` | SB3 on the learned reward, in the reward's env |
| `irl-gym bc DEMOS_DIR --out DIR` | behaviour cloning |
| `irl-gym evaluate AGENT --episodes N --seed S [--env ENV_ID] [--json]` | the env's return (and the learned return) of an agent directory, `random`, a `.zip` or `module:function`; highway agents also their style metrics |
| `irl-gym run [--style ...] [--algo ...] [--quick \\| --full] --out DIR [--rl-steps N] [--rl-seeds N] [--no-planner]` | the highway main job |
| `irl-gym inspect DIR` | summary of any Minari dataset |
"""


def _type(p, ctx) -> str:
    if p.param_type_name == "option" and p.is_flag:
        return "flag"
    return p.display_type(ctx).strip("<>").replace("|", ", ")


def _row(p, ctx) -> str:
    option = p.param_type_name == "option"
    name = " / ".join(f"`{o}`" for o in (p.opts + p.secondary_opts)) if option else f"`{p.name.upper()}`"
    help_text = (getattr(p, "help", None) or "").replace("|", "\\|").replace("\n", " ")
    if option and not p.is_flag and p.default not in (None, (), [], False) and not p.required:
        default = p.default.value if hasattr(p.default, "value") else p.default
        help_text += f" [default: {default}]"
    if p.required:
        help_text += " [required]"
    return f"| {name} | `{_type(p, ctx)}` | {help_text} |"


group = typer.main.get_command(app)
lines = [INTRO, "| command | what it does |", "|---|---|"]
commands = group.commands
for name, cmd in commands.items():
    lines.append(f"| [`irl-gym {name}`](#irl-gym-{name}) | {(cmd.help or '').split(chr(10) + chr(10))[0].replace(chr(10), ' ')} |")
for name, cmd in commands.items():
    lines += ["", f"## `irl-gym {name}`", "", (cmd.help or "").strip(), "", "```", f"irl-gym {name} [OPTIONS]"
              + "".join(f" {p.name.upper()}" for p in cmd.params if p.param_type_name == "argument"), "```", "",
              "| argument / option | type | description |", "|---|---|---|"]
    ctx = cmd.make_context(name, [], resilient_parsing=True)
    lines += [_row(p, ctx) for p in cmd.params if p.name not in ("help",)]
lines.append(TYPICAL)
with mkdocs_gen_files.open("cli.md", "w") as f:
    f.write("\n".join(lines) + "\n")
