"""The house rules a newcomer can rely on, checked on the source itself.

* Layers (``docs/dev/architecture.md``, its ``layers`` block): every import of a posevox module,
  at the top of a module or inside a function, goes to its own layer or one below; no modules
  import each other in a circle; every part of ``src/posevox`` has a layer.
* Size: a function (in ``src``, ``bench`` or ``tests``) over 80 lines is listed as a warning,
  one over 120 fails: a function should fit a screen, and a long one reads better as named
  steps.
* Interfaces: no package imports another one's private names (a leading underscore); the
  runtime needs no ``type: ignore`` (its nets meet through :mod:`posevox.nets.stage`).
"""

from __future__ import annotations

import ast
import functools
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
ARCHITECTURE = ROOT / "docs" / "dev" / "architecture.md"
SIZE_WARN = 80
SIZE_MAX = 120


@dataclass(frozen=True)
class Import:
    """One import of a posevox module: ``module`` (in ``path``, at ``line``) imports ``target``."""

    module: str
    target: str
    path: Path
    line: int


def _shown(path: Path) -> Path:
    return path.relative_to(ROOT) if path.is_relative_to(ROOT) else path


def read_layers(doc: Path) -> dict[str, int]:
    """The part -> layer rank (0 = the bottom) of the doc's ``layers`` block (top layer first;
    each line ``NAME part part ...``; a part is what follows ``posevox.``, ``posevox`` itself)."""
    block = re.search(r"```layers\n(.*?)```", doc.read_text(encoding="utf-8"), re.S)
    assert block is not None, f"{doc}: no ```layers block"
    lines = [ln.split() for ln in block.group(1).splitlines() if ln.strip()]
    ranks: dict[str, int] = {}
    for rank, (_name, *parts) in enumerate(reversed(lines)):
        for part in parts:
            assert part not in ranks, f"{doc}: {part} is in two layers"
            ranks[part] = rank
    return ranks


def layer_names(doc: Path) -> dict[int, str]:
    """Layer rank -> its name, as :func:`read_layers` counts."""
    block = re.search(r"```layers\n(.*?)```", doc.read_text(encoding="utf-8"), re.S)
    assert block is not None
    lines = [ln.split() for ln in block.group(1).splitlines() if ln.strip()]
    return {rank: ln[0] for rank, ln in enumerate(reversed(lines))}


def modules(src: Path) -> dict[str, Path]:
    """Every module under ``src/posevox`` by its dotted name (a package by its own)."""
    out = {}
    for path in sorted((src / "posevox").rglob("*.py")):
        parts = path.relative_to(src).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def part_of(module: str) -> str:
    """``posevox.lab.stream`` -> ``lab``; ``posevox`` -> ``posevox``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def _named(node: ast.AST, package: str, mods: dict[str, Path]) -> list[str]:
    """The modules an import statement (or an ``import_module("...")`` call) names."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if isinstance(node, ast.ImportFrom):
        base = node.module or ""
        if node.level:
            up = package.split(".")[: len(package.split(".")) - node.level + 1]
            base = ".".join([*up, base] if base else up)
        return [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
    if isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
        func = node.func
        name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
        if name == "import_module" and isinstance(node.args[0].value, str):
            return [node.args[0].value]
    return []


@functools.cache
def imports(src: Path) -> list[Import]:
    """Every import of a posevox module in ``src``, wherever it stands (in a function, under
    ``TYPE_CHECKING``), relative ones resolved; ``from PKG import NAME`` is an import of
    ``PKG.NAME`` where that is a module, else of ``PKG``. ``importlib.import_module("...")``
    with a literal name counts too."""
    mods = modules(src)
    found: list[Import] = []
    for mod, path in mods.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            for t in _named(node, package, mods):
                if t != "posevox" and not t.startswith("posevox."):
                    continue
                while t not in mods and "." in t:
                    t = t.rpartition(".")[0]
                if t != mod:
                    found.append(Import(mod, t, path, getattr(node, "lineno", 0)))
    return found


def upward_imports(found: list[Import], ranks: dict[str, int], names: dict[int, str]
                   ) -> list[str]:
    """One line per import that goes to a layer above its module's."""
    out = []
    for imp in found:
        a, b = part_of(imp.module), part_of(imp.target)
        if a in ranks and b in ranks and ranks[b] > ranks[a]:
            out.append(f"{_shown(imp.path)}:{imp.line}: {imp.module} ({names[ranks[a]]}) imports "
                       f"{imp.target} ({names[ranks[b]]}, a layer above)")
    return out


def circles(found: list[Import]) -> list[list[str]]:
    """The groups of modules that import each other in a circle (Tarjan's strongly connected
    components of more than one module), each sorted."""
    graph: dict[str, set[str]] = {}
    for imp in found:
        graph.setdefault(imp.module, set()).add(imp.target)
        graph.setdefault(imp.target, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    groups: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            w = next(children, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                group = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    group.append(w)
                    if w == v:
                        break
                if len(group) > 1:
                    groups.append(sorted(group))
    return sorted(groups)


def long_functions(roots: list[Path], limit: int) -> list[tuple[int, str]]:
    """(lines, ``path:line: name``) of every function or method over ``limit`` lines, from its
    ``def`` to its last line, longest first."""
    out = []
    for root in roots:
        for path in sorted(root.rglob("*.py")):
            tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
            for node in ast.walk(tree):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    n = (node.end_lineno or node.lineno) - node.lineno + 1
                    if n > limit:
                        out.append((n, f"{_shown(path)}:{node.lineno}: {node.name}"))
    return sorted(out, reverse=True)


# ------------------------------------------------------------------------------------ the tree


def test_every_part_of_the_source_has_a_layer() -> None:
    ranks = read_layers(ARCHITECTURE)
    parts = {part_of(m) for m in modules(SRC)}
    assert sorted(parts - set(ranks)) == [], f"add them to the layers block of {ARCHITECTURE}"
    assert sorted(set(ranks) - parts) == [], f"{ARCHITECTURE} names parts that are gone"


def test_imports_go_down_the_layers() -> None:
    bad = upward_imports(imports(SRC), read_layers(ARCHITECTURE), layer_names(ARCHITECTURE))
    assert bad == [], "\n".join(bad)


def test_no_modules_import_each_other_in_a_circle() -> None:
    found = circles(imports(SRC))
    assert found == [], "\n".join(" <-> ".join(g) for g in found)


def test_functions_fit_a_screen() -> None:
    roots = [SRC, ROOT / "bench", ROOT / "tests"]
    near = [f"  {where}: {n} lines" for n, where in long_functions(roots, SIZE_WARN)
            if n <= SIZE_MAX]
    if near:
        warnings.warn(f"{len(near)} functions over {SIZE_WARN} lines (split them into named "
                      "steps):\n" + "\n".join(near), stacklevel=1)
    too_long = [f"{where}: {n} lines" for n, where in long_functions(roots, SIZE_MAX)]
    assert too_long == [], f"over {SIZE_MAX} lines:\n" + "\n".join(too_long)


# a private name another package uses today, each with why it is still there
PRIVATE_ALLOWED: set[tuple[str, str]] = set()


def private_imports(src: Path) -> list[tuple[str, str, str]]:
    """(module, ``path:line``, what) of every import of another part's private name: a module or
    a name with a leading underscore inside a part that is not the importer's own (a part is
    what the layers block names: ``posevox._io`` is one, so its users are fine)."""
    mods = modules(src)
    out = []
    for mod, path in mods.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names = [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for full in names:
                parts = full.split(".")
                if parts[0] != "posevox" or len(parts) < 3 or part_of(full) == part_of(mod):
                    continue
                if any(p.startswith("_") and not p.startswith("__") for p in parts[2:]):
                    out.append((mod, f"{_shown(path)}:{node.lineno}", full))
    return out


def test_no_package_imports_another_ones_private_names() -> None:
    found = [f"{where}: {mod} imports {what}" for mod, where, what in private_imports(SRC)
             if (mod, what) not in PRIVATE_ALLOWED]
    assert found == [], "\n".join(found)
    stale = PRIVATE_ALLOWED - {(mod, what) for mod, _, what in private_imports(SRC)}
    assert not stale, f"no longer imported, drop from PRIVATE_ALLOWED: {sorted(stale)}"


def type_ignores(root: Path) -> list[str]:
    """``path:line`` of every ``type: ignore`` comment under ``root``."""
    return [f"{_shown(path)}:{i}" for path in sorted(root.rglob("*.py"))
            for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
            if "type: ignore" in line]


def test_the_runtime_needs_no_type_ignore() -> None:
    # the nets and engines meet through the protocols of posevox.nets.stage: a net the
    # checker cannot follow is a net the next reader cannot follow either
    found = type_ignores(SRC / "posevox" / "runtime")
    assert found == [], "\n".join(found)


# --------------------------------------------------------------------------- the checks' own


def _tree(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = root / "src" / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return root / "src"


def test_the_checks_find_an_upward_import_a_circle_and_a_long_function(tmp_path: Path) -> None:
    src = _tree(tmp_path, {
        "posevox/__init__.py": "",
        "posevox/sensing/__init__.py": "",
        "posevox/sensing/sources.py": (
            "class Source:\n    pass\n\n\ndef open_source(spec):\n"
            "    from posevox.lab.stream import LabSource\n    return LabSource(spec)\n"
        ),
        "posevox/lab/__init__.py": "from . import stream\n",
        "posevox/lab/stream.py": (
            "from posevox.sensing.sources import Source\n\n\nclass LabSource(Source):\n"
            "    pass\n"
        ),
        "posevox/lab/long.py": "def f():\n" + "    x = 1\n" * 130,
    })
    doc = tmp_path / "arch.md"
    doc.write_text("```layers\nlab  lab\nsensing  sensing\nbase  posevox\n```\n")
    found = imports(src)
    assert Import("posevox.lab", "posevox.lab.stream", src / "posevox/lab/__init__.py", 1) \
        in found  # a relative import, resolved
    bad = upward_imports(found, read_layers(doc), layer_names(doc))
    assert bad == [f"{src / 'posevox/sensing/sources.py'}:6: posevox.sensing.sources (sensing) "
                   "imports posevox.lab.stream (lab, a layer above)"]
    assert circles(found) == [["posevox.lab.stream", "posevox.sensing.sources"]]
    assert long_functions([src], SIZE_MAX) == [(131, f"{src / 'posevox/lab/long.py'}:1: f")]
    assert long_functions([src], 200) == []


def test_the_check_finds_a_private_name_of_another_package(tmp_path: Path) -> None:
    src = _tree(tmp_path, {
        "posevox/__init__.py": "__version__ = '1'\n",
        "posevox/_io.py": "def write():\n    pass\n",
        "posevox/lab/__init__.py": "",
        "posevox/lab/render.py": "def _rays():\n    pass\n",
        "posevox/lab/scene.py": "from posevox.lab.render import _rays\n",
        "posevox/cli/__init__.py": "",
        "posevox/cli/main.py": ("from posevox import __version__\nfrom posevox._io import write\n"
                                "from posevox.lab.render import _rays\n"),
    })
    assert private_imports(src) == [
        ("posevox.cli.main", f"{src / 'posevox/cli/main.py'}:3", "posevox.lab.render._rays")]


def test_a_layer_block_naming_a_part_twice_is_refused(tmp_path: Path) -> None:
    doc = tmp_path / "arch.md"
    doc.write_text("```layers\ntop  a b\nbottom  b\n```\n")
    with pytest.raises(AssertionError, match="b is in two layers"):
        read_layers(doc)
