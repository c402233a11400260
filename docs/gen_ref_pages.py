"""Generate one API reference page per public module of ``irl_gym`` and ``wrappers``.

Run by mkdocs-gen-files at build time: it walks the package folders, so modules that move, appear or go
away need no edit here. Private modules (``_name.py``) are skipped; a package's ``__init__.py`` becomes its
section's index page (mkdocs-section-index) and ``reference/SUMMARY.md`` the section's nav (mkdocs-literate-nav).
"""

from pathlib import Path

import mkdocs_gen_files

ROOT = Path(__file__).parent.parent
PACKAGES = ("irl_gym", "wrappers")

nav = mkdocs_gen_files.Nav()

for package in PACKAGES:
    for path in sorted((ROOT / package).rglob("*.py")):
        module_path = path.relative_to(ROOT).with_suffix("")
        parts = tuple(module_path.parts)
        if parts[-1] == "__main__":
            continue
        if any(part.startswith("_") and part != "__init__" for part in parts):
            continue  # private modules (and anything inside a private package)
        doc_path = module_path.with_suffix(".md")
        if parts[-1] == "__init__":
            parts = parts[:-1]
            doc_path = doc_path.with_name("index.md")
        full_doc_path = Path("reference", doc_path)
        nav[parts] = doc_path.as_posix()
        with mkdocs_gen_files.open(full_doc_path, "w") as fd:
            fd.write(f"# `{'.'.join(parts)}`\n\n::: {'.'.join(parts)}\n")
        mkdocs_gen_files.set_edit_path(full_doc_path, path.relative_to(ROOT))

with mkdocs_gen_files.open("reference/SUMMARY.md", "w") as nav_file:
    nav_file.writelines(nav.build_literate_nav())
