"""The documentation: the MkDocs site builds with --strict, and the README stays a short, user-facing page."""

import os
import pathlib
import re
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = ROOT / "docs"

# Product text speaks to users: no issue numbers, internal run names or work-session labels.
FORBIDDEN = {
    "issue reference (#<digit>)": re.compile(r"#\d"),
    "internal run name": re.compile(r"flagship7", re.IGNORECASE),
    "session label": re.compile(r"\bsession \d", re.IGNORECASE),
}


def _doc_files():
    return [README] + sorted(p for p in DOCS.rglob("*") if p.is_file() and p.suffix in (".md", ".py", ".js", ".yml"))


def test_readme_is_short_and_keeps_the_command_markers():
    text = README.read_text(encoding="utf-8")
    assert README.stat().st_size <= 20_000, f"README.md is {README.stat().st_size} bytes, the limit is 20 000"
    for marker in ("main-command", "test-command"):
        block = re.search(rf"<!-- {marker} -->\n```\n(.+)\n```\n<!-- /{marker} -->", text)
        assert block, f"README.md lost its <!-- {marker} --> ... <!-- /{marker} --> fenced block"
        assert block.group(1).startswith("python3 -m venv .venv")


def test_no_internal_references_in_readme_or_docs():
    found = []
    for path in _doc_files():
        for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for what, pattern in FORBIDDEN.items():
                if pattern.search(line):
                    found.append(f"{path.relative_to(ROOT)}:{lineno}: {what}: {line.strip()[:100]}")
    assert not found, "\n".join(found)


def test_mkdocs_build_strict(tmp_path):
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1", DISABLE_MKDOCS_2_WARNING="true")
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    assert (tmp_path / "site" / "index.html").is_file()
    assert (tmp_path / "site" / "reference" / "irl_gym" / "index.html").is_file()
