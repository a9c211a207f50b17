"""MkDocs hook: the API reference, one page per module or subpackage of ``jgppn``.

The pages are generated at build time from the package tree (``on_files``) and listed in the
navigation under "API reference" (``on_config``), so the reference always documents the
modules that exist: a module that moves or appears needs no edit here. mkdocstrings renders
each page from the docstrings; ``jgppn/__init__.py`` exports its public names lazily
(``_EXPORTS``), so its page lists each name with the module that defines it.
"""

from __future__ import annotations

import ast
import os

from mkdocs.structure.files import File

PACKAGE = "jgppn"
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
_pages: dict[str, str] = {}  # src_uri -> markdown


def _public(name: str) -> bool:
    return not name.startswith("_")


def _modules(directory: str, dotted: str) -> list[str]:
    """Every public module and subpackage under ``directory``, depth first, sorted."""
    found = []
    for entry in sorted(os.listdir(directory)):
        path = os.path.join(directory, entry)
        if entry.endswith(".py") and _public(entry[:-3]):
            found.append(f"{dotted}.{entry[:-3]}")
        elif (os.path.isdir(path) and _public(entry)
              and os.path.exists(os.path.join(path, "__init__.py"))):
            found.append(f"{dotted}.{entry}")
            found += _modules(path, f"{dotted}.{entry}")
    return found


def _exports() -> dict[str, tuple[str, ...]]:
    """``jgppn._EXPORTS`` read from the source (nothing is imported)."""
    with open(os.path.join(ROOT, PACKAGE, "__init__.py")) as handle:
        tree = ast.parse(handle.read())
    for node in tree.body:
        if (isinstance(node, ast.Assign) and len(node.targets) == 1
                and getattr(node.targets[0], "id", None) == "_EXPORTS"):
            return ast.literal_eval(node.value)
    return {}


def _build() -> tuple[dict[str, str], list[dict[str, str]]]:
    """Pages by file name and the navigation entries, from the package tree as it is now."""
    package_dir = os.path.join(ROOT, PACKAGE)
    modules = _modules(package_dir, PACKAGE)
    top = [m for m in modules if m.count(".") == 1]
    page_of = {m: f"api/{m.split('.')[1]}.md" for m in top}
    for module in modules:  # a submodule is documented on its top-level subpackage's page
        page_of.setdefault(module, page_of[".".join(module.split(".")[:2])])

    rows = []
    for module, names in sorted(_exports().items()):
        target = page_of.get(module)
        link = f"[`{module}`]({os.path.basename(target)})" if target else f"`{module}`"
        rows.append(f"| {', '.join(f'`{n}`' for n in names)} | {link} |")
    index = [f"# `{PACKAGE}`", "", f"::: {PACKAGE}", "    options:", "      members: false",
             "      show_root_heading: false", "",
             "## Public names", "",
             f"`import {PACKAGE}` gives these names; each is defined in the module beside it.",
             "", "| names | module |", "|---|---|", *rows, "",
             "## Modules", "", *[f"- [`{m}`]({os.path.basename(page_of[m])})" for m in top], ""]
    pages = {"api/index.md": "\n".join(index)}
    for module in top:
        subs = [m for m in modules if m.startswith(module + ".")]
        text = [f"# `{module}`", "", f"::: {module}", "    options:",
                "      show_root_heading: false",
                ""]
        for sub in subs:
            text += [f"## `{sub}`", "", f"::: {sub}", "    options:",
                     "      show_root_heading: false", "      heading_level: 3", ""]
        pages[page_of[module]] = "\n".join(text)
    nav = [{"Overview": "api/index.md"}] + [{m: page_of[m]} for m in top]
    return pages, nav


def on_config(config, **kwargs):
    pages, nav = _build()
    _pages.clear()
    _pages.update(pages)
    config["nav"] = [*(config["nav"] or []), {"API reference": nav}]
    return config


def on_files(files, config, **kwargs):
    for uri, content in _pages.items():
        files.append(File.generated(config, uri, content=content))
    return files
