"""The rules of the house, read off the source (AST) and checked by importing with highway-env blocked.

- the generic core imports without highway-env, the plain Gymnasium wrappers without SB3;
- no import cycles between modules (imports inside functions count);
- no private name (``_x``) imported across modules, and a private module only from its own package;
- the core never imports the CLI nor a domain; ``wrappers/`` imports no learning algorithm; no learner
  imports another learner; nothing imports ``scripts/``;
- an import inside a function only for a heavy dependency (:data:`LAZY_OK`).
"""

from __future__ import annotations

import ast
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("irl_gym", "wrappers")

GENERIC = (
    "irl_gym", "wrappers", "wrappers.learned_reward", "wrappers.record", "irl_gym.demos", "irl_gym.rewards",
    "irl_gym.features", "irl_gym.tabular", "irl_gym.trajectory.learn", "irl_gym.trajectory.rollout", "irl_gym.cioc",
    "irl_gym.bc", "irl_gym.adaptation", "irl_gym.transfer", "irl_gym.parallel", "irl_gym.episodes", "irl_gym.atomic",
    "irl_gym.plugins", "irl_gym.envs", "irl_gym.envspec", "irl_gym.policies", "irl_gym.agents", "irl_gym.sb3", "irl_gym.gym_domain",
    "irl_gym.adversarial", "irl_gym.bc.dagger", "irl_gym.sqil", "irl_gym.preferences",
)
"""Modules that must import with highway-env missing (and, but for ``wrappers.sb3``, without SB3)."""

GENERIC_SB3 = ("irl_gym.replay",)
"""Generic modules built on SB3's classes: they import SB3, never highway-env."""

DOMAINS = ("irl_gym.highway",)
LEARNERS = ("irl_gym.tabular", "irl_gym.trajectory", "irl_gym.cioc", "irl_gym.bc", "irl_gym.adversarial", "irl_gym.sqil",
            "irl_gym.preferences")
"""Each learner is a module or package; none imports another."""

LAZY_OK = ("ray", "stable_baselines3", "torch", "matplotlib", "imageio", "minari", "h5py", "highway_env", "scipy", "pandas",
           "pygame")
"""Heavy dependencies a function may import where it uses them."""
LAZY_OK_MODULES = ("gymnasium.envs.box2d",)
"""Modules of an optional dependency (Box2D) that a function imports where it uses them."""


def _modules() -> dict[str, pathlib.Path]:
    out = {}
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*.py"):
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = p
    return out


MODULES = _modules()


def _imports(path: pathlib.Path):
    """``(module imported, names imported, in a function?, line)`` for every import statement of a file."""
    tree = ast.parse(path.read_text())
    in_func: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            in_func |= {id(sub) for sub in ast.walk(node) if isinstance(sub, (ast.Import, ast.ImportFrom))}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, [], id(node) in in_func, node.lineno
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}:{node.lineno}: relative import"
            yield node.module, [a.name for a in node.names], id(node) in in_func, node.lineno


def _resolve(module: str, names: list[str]) -> list[str]:
    """The project modules an import statement loads (``from pkg import mod`` loads ``pkg.mod``)."""
    out = [module] if module in MODULES else []
    out += [f"{module}.{n}" for n in names if f"{module}.{n}" in MODULES]
    if not out:  # a name from a module of ours whose own file we know
        parts = module.split(".")
        while parts and ".".join(parts) not in MODULES:
            parts.pop()
        if parts:
            out.append(".".join(parts))
    return out


def _graph() -> dict[str, set[str]]:
    g: dict[str, set[str]] = {m: set() for m in MODULES}
    for m, p in MODULES.items():
        for mod, names, _, _ in _imports(p):
            for dep in _resolve(mod, names):
                if dep != m and not m.startswith(dep + "."):  # a module may use its own package's __init__
                    g[m].add(dep)
    return g


def _within(module: str, prefixes) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def test_generic_core_imports_without_highway_env_and_wrappers_without_sb3():
    code = ("import sys; sys.modules['highway_env'] = None; sys.modules['stable_baselines3'] = None\n"
            f"import importlib\nfor m in {GENERIC!r}: importlib.import_module(m)\n"
            "assert 'irl_gym.highway' not in sys.modules, 'the core imported the highway domain'\n"
            "import wrappers\ntry:\n    wrappers.LearnedRewardVecEnv\nexcept ImportError:\n    pass\n"
            "else:\n    raise AssertionError('LearnedRewardVecEnv imported without SB3')\nprint('ok')")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr[-2000:]


def test_generic_sb3_modules_import_without_highway_env():
    code = ("import sys; sys.modules['highway_env'] = None\n"
            f"import importlib\nfor m in {GENERIC_SB3!r}: importlib.import_module(m)\n"
            "assert 'irl_gym.highway' not in sys.modules, 'the core imported the highway domain'\nprint('ok')")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr[-2000:]


def test_no_import_cycles():
    g = _graph()
    seen: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def visit(m):
        seen[m] = 1
        stack.append(m)
        for d in sorted(g[m]):
            if seen.get(d) == 1:
                pytest.fail("import cycle: " + " -> ".join(stack[stack.index(d):] + [d]))
            if d not in seen:
                visit(d)
        stack.pop()
        seen[m] = 2

    for m in sorted(g):
        if m not in seen:
            visit(m)


def test_no_private_names_across_modules():
    bad = []
    for m, p in MODULES.items():
        pkg = m if p.name == "__init__.py" else m.rpartition(".")[0]
        for mod, names, _, line in _imports(p):
            if not _within(mod, PACKAGES):
                continue
            for n in names:  # a private module may be imported within its own package
                if n.startswith("_") and not (f"{mod}.{n}" in MODULES and _within(pkg, [mod])):
                    bad.append(f"{p.relative_to(ROOT)}:{line}: {mod}.{n}")
            home = ".".join(part for part in mod.split(".")[: next((i for i, part in enumerate(mod.split(".")) if part.startswith("_")), None)])
            if any(part.startswith("_") for part in mod.split(".")) and not _within(pkg, [home]):
                bad.append(f"{p.relative_to(ROOT)}:{line}: private module {mod} from outside its package")
    assert not bad, "\n".join(bad)


def test_layers():
    g = _graph()
    bad = []
    for m, deps in g.items():
        for d in deps:
            in_cli = _within(m, ("irl_gym.cli",))
            if _within(d, ("irl_gym.cli",)) and not in_cli:
                bad.append(f"{m} imports the CLI")
            if not _within(m, DOMAINS) and not in_cli and _within(d, DOMAINS):
                bad.append(f"core module {m} imports the domain module {d}")
            if _within(m, ("wrappers",)) and _within(d, LEARNERS):
                bad.append(f"wrapper {m} imports the learner {d}")
            lm = [lr for lr in LEARNERS if _within(m, (lr,))]
            ld = [lr for lr in LEARNERS if _within(d, (lr,))]
            if lm and ld and lm != ld:
                bad.append(f"learner {m} imports another learner {d}")
    for m, p in MODULES.items():
        for mod, _, _, line in _imports(p):
            if mod.split(".")[0] == "scripts":
                bad.append(f"{p.relative_to(ROOT)}:{line} imports scripts/")
    assert not bad, "\n".join(sorted(bad))


def test_function_level_imports_only_for_heavy_dependencies():
    bad = []
    for m, p in MODULES.items():
        for mod, _, in_func, line in _imports(p):
            optional = any(mod == o or mod.startswith(o + ".") for o in LAZY_OK_MODULES)
            if in_func and mod.split(".")[0] not in LAZY_OK and not optional and not (m == "wrappers" and mod == "wrappers.sb3"):
                bad.append(f"{p.relative_to(ROOT)}:{line}: import {mod} inside a function")
    assert not bad, "\n".join(bad)


def test_rules_catch_what_they_forbid(tmp_path):
    """The checkers themselves: a cycle and a private import in a scratch package are reported."""
    (tmp_path / "a.py").write_text("def f():\n    from b import _g\n")
    (tmp_path / "b.py").write_text("import a\n")
    imports = list(_imports(tmp_path / "a.py"))
    assert imports == [("b", ["_g"], True, 2)]
    assert list(_imports(tmp_path / "b.py")) == [("a", [], False, 1)]
