"""Every CLI of the package is a ``[project.scripts]`` entry, and every entry names a ``main``."""

from __future__ import annotations

import ast
import importlib
import inspect
import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# source folders -> the package they install as (pyproject's package-dir)
SOURCES = {"fast_warp": "fast_warp", "kernels": "fast_warp.kernels", "training": "fast_warp.training"}


def scripts() -> dict[str, str]:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]


def cli_modules() -> set[str]:
    """Modules runnable with ``python -m`` (``if __name__ == "__main__"``)."""
    out = set()
    for folder, package in SOURCES.items():
        for path in (ROOT / folder).rglob("*.py"):
            if re.search(r'^if __name__ == "__main__":', path.read_text(), re.M):
                rel = path.relative_to(ROOT / folder).with_suffix("")
                out.add(".".join([package, *rel.parts]))
    return out


def test_every_cli_is_a_script():
    assert cli_modules() - {t.partition(":")[0] for t in scripts().values()} == set()


def test_every_script_exits_with_a_status():
    """The entry point returns None or an int: anything else becomes ``sys.exit(obj)``, status 1."""
    for name, target in scripts().items():
        module, _, attr = target.partition(":")
        fn = getattr(importlib.import_module(module), attr)
        assert inspect.signature(fn).return_annotation in ("None", "int"), name


def test_no_library_module_imports_a_cli():
    """CLIs sit on top: a library module importing one (even for type hints) makes an import circle."""
    # entry-only modules (training.checkpoint and eval.curves are libraries with a CLI as well)
    # (adapt_merge is the adapt CLI's --merge, loaded by it on demand: CLI code, on top like it)
    clis = {m for m in cli_modules() if m.endswith(".__main__")} | {
        "fast_warp.train", "fast_warp.adapt", "fast_warp.adapt_merge"}  # fmt: skip
    for folder, package in SOURCES.items():
        for path in (ROOT / folder).rglob("*.py"):
            rel = path.relative_to(ROOT / folder).with_suffix("")
            me = ".".join([package, *rel.parts])
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and node.module:
                    names = {node.module, *(f"{node.module}.{a.name}" for a in node.names)}
                elif isinstance(node, ast.Import):
                    names = {a.name for a in node.names}
                else:
                    continue
                assert me in clis or not names & clis, f"{me} imports a CLI: {names & clis}"
