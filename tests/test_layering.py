"""The layering rule of ``src/goalassign`` (issue 17), read from the source with ``ast``: nothing is imported.

How an import is read:

* every ``import`` and ``from ... import`` anywhere in a module counts, a function-level one
  included (it is an edge at run time), except those under ``if TYPE_CHECKING:`` (they never run);
* a relative import resolves to the module it names: ``from .m import x`` names ``m``, or the
  module ``m.x`` when there is one; ``from .. import x`` in ``goalassign.cli`` names the package
  root ``goalassign`` unless ``goalassign.x`` is a module;
* an import of a name that is not a module of the package (``import goalassign.cli.nothing``)
  names the longest module prefix that exists.

What is asserted, one case of :func:`test_module` per check of :data:`CHECKS` and module of the
package (ids like ``layering-execution.run``):

* (a) ``no_cycle``: no import cycle (a module reaches itself through no chain of imports);
* (b) ``no_root_import``: no library module outside ``cli/`` imports the package root ``goalassign``;
* (c) ``no_long_function``: no function over :data:`MAX_FUNCTION_LINES` lines (docstring excluded),
  numba kernels excepted;
* (d) ``layering``: with :data:`LAYERS` lowest first, no module imports a module of a higher layer,
  and the :data:`FORBIDDEN` and :data:`ONLY_FROM` rules hold (execution never reaches a model call;
  the LLM policy is known only to ``llm`` and ``policies``); ``in_a_layer``: every module is in a
  layer, so a new module fails until it is placed.

The table here is the source of truth; ``docs/architecture.md`` shows it. A failure names the
module, then each offending import (file, line, statement, the module it names) and why.

:data:`PENDING` holds the cases that fail while issue 17 is being worked on, each marked
``xfail(strict=True)``: a case that starts passing fails until its entry is removed, so the list
only shrinks and hides nothing. It is empty when issue 17 is done.
"""

from __future__ import annotations

import ast
import functools
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

#: Cases of :func:`test_module` that fail until issue 17 is done: (check, module) -> what is missing.
#: Empty at the end.
PENDING: dict[tuple[str, str], str] = {}

PKG = "goalassign"
SRC = Path(__file__).resolve().parents[1] / "src" / PKG
#: Longest function allowed (lines, the docstring excluded).
MAX_FUNCTION_LINES = 60

#: The layers, lowest first: (name, module prefixes relative to ``goalassign``). A prefix names a
#: module and everything under it (``llm`` is ``goalassign.llm`` and ``goalassign.llm.cache``); a
#: module belongs to the layer of its longest matching prefix. A module may import its own layer and
#: the layers below it, never one above.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    # data and files: errors, limits, the world and its loaders and generators, the images of a world
    ("foundation", ("errors", "fileio", "vocab", "db", "redact", "version", "gridmask", "worldlimits", "world",
                    "events", "movingai", "lorr", "tasks", "generate", "layouts", "render", "experiment.executors")),
    # what is computed on a world: distances, assignments, the protocol, MAPF plans and steps
    ("matrices", ("distance", "fieldcache", "solvers", "protocol", "mapf", "pibt")),
    # what agents observe and what an episode records (the record of a model call included)
    ("state", ("state", "records", "runtime", "llm.callrecord")),
    ("llm", ("llm",)),
    # the ranking policies, and the spec that names a policy and its options
    ("policies", ("policies", "spec")),
    # running an episode: the execution models, and lifelong episodes (issue 20)
    ("execution", ("execution", "lifelong")),
    ("outputs", ("bench", "replay", "report", "report_figures", "report_settings", "scoring", "stats",
                 "experiment.store")),
    ("experiments", ("experiment", "study")),
    # the command line and the package root (which only re-exports)
    ("entry points", ("cli", "")),
)


#: importer prefix -> (prefixes it must not import, why): rules the layer order alone does not give.
FORBIDDEN: dict[str, tuple[tuple[str, ...], str]] = {
    "execution": (("llm", "policies.llm"), "execution runs any Policy; the model calls live behind it"),
}
#: imported prefix -> (the only importer prefixes allowed besides its own modules, why).
ONLY_FROM: dict[str, tuple[tuple[str, ...], str]] = {
    "policies.llm": (("llm", "policies"), "nothing outside llm/ and policies/ knows the LLM policy"),
}


# ---------------------------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class Import:
    """One import statement's edge: ``module`` imports ``target`` at ``line``."""

    module: str
    line: int
    statement: str
    target: str

    def __str__(self) -> str:
        return f"{where(self.module)}:{self.line}: {self.statement}  (-> {short(self.target)})"


def short(module: str) -> str:
    """``goalassign.llm.cache`` -> ``llm.cache``; the root stays ``goalassign``."""
    return module[len(PKG) + 1:] if module.startswith(PKG + ".") else module


def _name(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@functools.cache
def sources() -> dict[str, Path]:
    """Every module of the package: dotted name -> file."""
    return {_name(p): p for p in sorted(SRC.rglob("*.py"))}


def where(module: str) -> str:
    """The file of ``module``, as a path from the repository root (``src/goalassign/llm/cache.py``)."""
    return sources()[module].relative_to(SRC.parent.parent).as_posix()


@functools.cache
def tree(module: str) -> ast.Module:
    return ast.parse(sources()[module].read_text(encoding="utf-8"), filename=str(sources()[module]))


def _known(name: str) -> str | None:
    """The longest prefix of ``name`` that is a module of the package (None: not the package's)."""
    while name and name not in sources():
        name = name.rpartition(".")[0]
    return name or None


def _type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


class _Reader(ast.NodeVisitor):
    """The package-internal imports of one module (see the module docstring for the reading)."""

    def __init__(self, module: str) -> None:
        self.module = module
        self.package = module if sources()[module].name == "__init__.py" else module.rpartition(".")[0]
        self.found: list[Import] = []

    def visit_If(self, node: ast.If) -> None:
        if _type_checking(node.test):
            for child in node.orelse:
                self.visit(child)
        else:
            self.generic_visit(node)

    def _add(self, node: ast.stmt, name: str) -> None:
        target = _known(name)
        if target is not None and target != self.module:
            self.found.append(Import(self.module, node.lineno, ast.unparse(node), target))

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            if alias.name.split(".")[0] == PKG:
                self._add(node, alias.name)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        if node.level:
            parts = self.package.split(".")
            base = ".".join(parts[:len(parts) - (node.level - 1)] + ([node.module] if node.module else []))
        else:
            base = node.module or ""
        if base.split(".")[0] != PKG:
            return
        for alias in node.names:
            full = f"{base}.{alias.name}"
            self._add(node, full if full in sources() else base)


@functools.cache
def imports(module: str) -> tuple[Import, ...]:
    """The package-internal imports of ``module``, in source order."""
    reader = _Reader(module)
    reader.visit(tree(module))
    return tuple(sorted(reader.found, key=lambda i: (i.line, i.target)))


@functools.cache
def graph() -> dict[str, frozenset[str]]:
    return {m: frozenset(i.target for i in imports(m)) for m in sources()}


@functools.cache
def reach(module: str) -> frozenset[str]:
    """Every module that ``module`` reaches through one or more imports."""
    seen: set[str] = set()
    todo = list(graph()[module])
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo.extend(graph()[m])
    return frozenset(seen)


def cycle_of(module: str) -> list[str]:
    """The modules on a cycle through ``module`` (its strongly connected group), sorted; [] if none."""
    if module not in reach(module):
        return []
    return sorted(m for m in reach(module) if module in reach(m))


def _covered(module: str, prefix: str) -> bool:
    full = f"{PKG}.{prefix}" if prefix else PKG
    return module == full or (bool(prefix) and module.startswith(full + "."))


def _best(module: str, prefixes: Iterator[str]) -> str | None:
    """The longest of ``prefixes`` that covers ``module``."""
    hits = [p for p in prefixes if _covered(module, p)]
    return max(hits, key=lambda p: (len(p), p)) if hits else None


def layer_of(module: str) -> int | None:
    """Index in :data:`LAYERS` of ``module``'s layer (its longest matching prefix), None if none."""
    best = _best(module, (p for _, prefixes in LAYERS for p in prefixes))
    if best is None:
        return None
    return next(i for i, (_, prefixes) in enumerate(LAYERS) if best in prefixes)


def is_kernel(fn: ast.FunctionDef | ast.AsyncFunctionDef, compiled: set[str]) -> bool:
    """A numba kernel: decorated with a jit-like decorator, or passed to one (``numba.njit(...)(fn)``)."""
    return fn.name in compiled or any(
        any(word in ast.unparse(d) for word in ("jit", "vectorize", "stencil")) for d in fn.decorator_list)


def _compiled_names(module: ast.Module) -> set[str]:
    """Names handed to a jit call anywhere in the module (``numba.njit(cache=True)(_augment)``)."""
    return {arg.id for node in ast.walk(module) if isinstance(node, ast.Call) and "jit" in ast.unparse(node.func)
            for arg in node.args if isinstance(arg, ast.Name)}


def body_lines(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """Lines of ``fn`` from its ``def`` to its end, its docstring excluded."""
    lines = (fn.end_lineno or fn.lineno) - fn.lineno + 1
    first = fn.body[0]
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
        lines -= (first.end_lineno or first.lineno) - first.lineno + 1
    return lines


def long_functions(module: str) -> list[str]:
    """``file:line name (n lines)`` of each non-kernel function of ``module`` over the limit."""
    compiled = _compiled_names(tree(module))
    out = []
    for fn in ast.walk(tree(module)):
        if isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef) and not is_kernel(fn, compiled):
            n = body_lines(fn)
            if n > MAX_FUNCTION_LINES:
                out.append(f"{where(module)}:{fn.lineno} {fn.name} ({n} lines)")
    return out


# ---------------------------------------------------------------------------------------------- the cases


def cases() -> list[Any]:
    """One case per check and module (id: ``check-module``); those in :data:`PENDING` marked strict xfail."""
    out = []
    for check in CHECKS:
        for m in sources():
            what = PENDING.get((check, short(m)))
            marks = [pytest.mark.xfail(strict=True, reason=f"issue 17: {what}")] if what is not None else []
            out.append(pytest.param(check, m, id=f"{check}-{short(m)}", marks=marks))
    return out


def cycle_problems(module: str) -> list[str]:
    """(a) The imports on a cycle through ``module`` (none: it is on no cycle)."""
    group = cycle_of(module)
    return [str(i) for m in group for i in imports(m) if i.target in group]


def root_problems(module: str) -> list[str]:
    """(b) The imports of the package root by ``module`` (the root itself and ``cli/`` may)."""
    if _covered(module, "cli") or module == PKG:
        return []
    return [str(i) for i in imports(module) if i.target == PKG]


def layer_problems(module: str) -> list[str]:
    """(d) The imports of ``module`` that reach a higher layer or break a :data:`FORBIDDEN` or
    :data:`ONLY_FROM` rule (a module in no layer: every import it has)."""
    mine = layer_of(module)
    out = []
    for imp in imports(module):
        theirs = layer_of(imp.target)
        if mine is None:
            out.append(f"{imp}: {short(module)} is in no layer")
        elif theirs is not None and theirs > mine:
            out.append(f"{imp}: layer '{LAYERS[theirs][0]}' is above '{LAYERS[mine][0]}'")
        out.extend(f"{imp}: {why}" for why in _rules_broken(module, imp.target))
    return out


def _rules_broken(module: str, target: str) -> list[str]:
    """Why importing ``target`` from ``module`` breaks a :data:`FORBIDDEN` or :data:`ONLY_FROM` rule."""
    out = []
    for importer, (targets, why) in FORBIDDEN.items():
        if _covered(module, importer) and any(_covered(target, t) for t in targets):
            out.append(why)
    for guarded, (importers, why) in ONLY_FROM.items():
        if _covered(target, guarded) and not _covered(module, guarded) and not any(
                _covered(module, i) for i in importers):
            out.append(why)
    return out


def _fail(module: str, problem: str, lines: list[str]) -> None:
    pytest.fail(f"{short(module)} {problem}:\n  " + "\n  ".join(lines), pytrace=False)


def place_problems(module: str) -> list[str]:
    """Why ``module`` is in no layer (none: it is in one)."""
    return [] if layer_of(module) is not None else [f"add a prefix for it to LAYERS in {Path(__file__).name}"]


def _layer_name(module: str) -> str:
    mine = layer_of(module)
    return LAYERS[mine][0] if mine is not None else "none"


#: check name -> (the problems of a module, the headline of its failure).
CHECKS: dict[str, tuple[Callable[[str], list[str]], Callable[[str], str]]] = {
    "no_cycle": (cycle_problems, lambda m: f"is on an import cycle of {len(cycle_of(m))} modules "
                                           f"({', '.join(map(short, cycle_of(m)))})"),
    "no_root_import": (root_problems, lambda m: "imports the package root (import the submodule that defines "
                                                "the name)"),
    "no_long_function": (long_functions, lambda m: f"has functions over {MAX_FUNCTION_LINES} lines"),
    "layering": (layer_problems, lambda m: f"(layer '{_layer_name(m)}') breaks the layering"),
    "in_a_layer": (place_problems, lambda m: "is in no layer"),
}


@pytest.mark.parametrize(("check", "module"), cases())
def test_module(check: str, module: str) -> None:
    """Each module passes each of :data:`CHECKS`: (a) ``no_cycle``, (b) ``no_root_import``, (c)
    ``no_long_function``, (d) ``layering`` and ``in_a_layer`` (see the module docstring)."""
    problems, headline = CHECKS[check]
    found = problems(module)
    if found:
        _fail(module, headline(module), found)


def test_the_table_names_only_real_modules_and_pending_only_real_cases() -> None:
    """A prefix that matches no module, a prefix in two layers, or a stale PENDING entry is a mistake."""
    prefixes = [p for _, group in LAYERS for p in group]
    assert len(prefixes) == len(set(prefixes)), "a prefix is in two layers"
    rules = [*FORBIDDEN.items(), *ONLY_FROM.items()]
    for p in [*prefixes, *(k for k, _ in rules), *(q for _, (qs, _) in rules for q in qs)]:
        assert any(_covered(m, p) for m in sources()), f"LAYERS/FORBIDDEN/ONLY_FROM prefix {p!r} matches no module"
    for check, module in PENDING:
        assert check in CHECKS, f"PENDING names no check: {check}"
        assert f"{PKG}.{module}" in sources() or module == PKG, f"PENDING names no module: {module}"


# ---------------------------------------------------------------------------------------------- the reader


_CACHED = (sources, tree, imports, graph, reach)


@pytest.fixture
def fake_package(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Callable[[dict[str, str]], None]]:
    """``fake_package({path: text})``: the checks read that package instead of ``src/goalassign``."""

    def make(files: dict[str, str]) -> None:
        for rel, text in files.items():
            p = tmp_path / "src" / PKG / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(text, encoding="utf-8")
        for fn in _CACHED:
            fn.cache_clear()
        monkeypatch.setattr(sys.modules[__name__], "SRC", tmp_path / "src" / PKG)

    yield make
    for fn in _CACHED:
        fn.cache_clear()


def test_the_reader_counts_function_level_and_relative_imports_but_not_type_checking(
        fake_package: Callable[[dict[str, str]], None]) -> None:
    """The reading of the module docstring, on a package made for it."""
    fake_package({
        "__init__.py": "",
        "a.py": ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .b import X\nelse:\n"
                 "    from . import c\n\ndef f():\n    from .b import y\n    import goalassign.sub.d\n"),
        "b.py": "from . import a\nfrom .sub import d\n",
        "c.py": "import os\nfrom goalassign import nothing\n",
        "sub/__init__.py": "from .. import b\n",
        "sub/d.py": "from ..c import z\nfrom . import e\n",
    })
    edges = {short(m): sorted(short(t) for t in ts) for m, ts in graph().items()}
    assert edges == {"goalassign": [], "a": ["b", "c", "sub.d"], "b": ["a", "sub.d"], "c": ["goalassign"],
                     "sub": ["b"], "sub.d": ["c", "sub"]}
    # a -> sub.d -> sub -> b -> a (``from . import e`` names the package sub: there is no module sub.e)
    assert [short(m) for m in cycle_of(f"{PKG}.a")] == ["a", "b", "sub", "sub.d"]
    assert cycle_of(f"{PKG}.c") == [] and cycle_of(PKG) == [] and cycle_problems(f"{PKG}.c") == []
    assert [i.line for i in imports(f"{PKG}.a")] == [5, 8, 9]
    assert cycle_problems(f"{PKG}.b") == [  # every import inside the cycle, none leaving it
        "src/goalassign/a.py:8: from .b import y  (-> b)", "src/goalassign/a.py:9: import goalassign.sub.d  (-> sub.d)",
        "src/goalassign/b.py:1: from . import a  (-> a)", "src/goalassign/b.py:2: from .sub import d  (-> sub.d)",
        "src/goalassign/sub/__init__.py:1: from .. import b  (-> b)",
        "src/goalassign/sub/d.py:2: from . import e  (-> sub)"]
    assert root_problems(f"{PKG}.c") == ["src/goalassign/c.py:2: from goalassign import nothing  (-> goalassign)"]


def test_the_layer_rules_name_each_offending_import(fake_package: Callable[[dict[str, str]], None],
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """A higher layer, a FORBIDDEN import and an ONLY_FROM import are each reported with their line."""
    fake_package({
        "__init__.py": "", "low.py": "def f():\n    from . import high\n", "high.py": "from . import low\n",
        "llm/__init__.py": "", "policies/__init__.py": "", "policies/llm.py": "from ..llm import x\n",
        "execution/__init__.py": "from ..llm import x\nfrom ..policies import llm\n",
        "report.py": "from .policies.llm import LLMPolicy\n",
    })
    monkeypatch.setattr(sys.modules[__name__], "LAYERS", (
        ("low", ("low",)), ("models", ("llm", "policies")), ("high", ("high", "execution", "report", ""))))
    assert layer_problems(f"{PKG}.high") == [] and layer_problems(f"{PKG}.policies.llm") == []
    assert layer_problems(f"{PKG}.low") == ["src/goalassign/low.py:2: from . import high  (-> high): "
                                            "layer 'high' is above 'low'"]
    assert layer_problems(f"{PKG}.execution") == [
        f"src/goalassign/execution/__init__.py:1: from ..llm import x  (-> llm): {FORBIDDEN['execution'][1]}",
        f"src/goalassign/execution/__init__.py:2: from ..policies import llm  (-> policies.llm): "
        f"{FORBIDDEN['execution'][1]}",
        f"src/goalassign/execution/__init__.py:2: from ..policies import llm  (-> policies.llm): "
        f"{ONLY_FROM['policies.llm'][1]}"]
    assert layer_problems(f"{PKG}.report") == [
        f"src/goalassign/report.py:1: from .policies.llm import LLMPolicy  (-> policies.llm): "
        f"{ONLY_FROM['policies.llm'][1]}"]


def test_long_functions_count_without_the_docstring_and_skip_kernels() -> None:
    body = "\n".join(f"    x{i} = {i}" for i in range(59))
    text = (f"def ok():\n    '''doc\n    more'''\n{body}\n\n"
            f"def long():\n{body}\n    x = 1\n    y = 2\n\n"
            f"@numba.njit(cache=True)\ndef kernel():\n{body}\n    x = 1\n    y = 2\n\n"
            f"def passed():\n{body}\n    x = 1\n    y = 2\n\nfast = numba.njit(passed)\n")
    module = ast.parse(text)
    compiled = _compiled_names(module)
    sizes = {fn.name: (body_lines(fn), is_kernel(fn, compiled)) for fn in module.body
             if isinstance(fn, ast.FunctionDef)}
    assert sizes == {"ok": (60, False), "long": (62, False), "kernel": (62, True), "passed": (62, True)}


# ---------------------------------------------------------------------------------------------- the version


def test_the_version_comes_from_the_metadata_and_its_fallback_matches_pyproject() -> None:
    """``goalassign.version`` (what library modules import instead of the root) reads the installed
    metadata; its fallback for an uninstalled tree is ``pyproject.toml``'s version."""
    import importlib.metadata
    import tomllib

    import goalassign
    from goalassign import version

    pyproject = tomllib.loads((SRC.parent.parent / "pyproject.toml").read_text(encoding="utf-8"))
    assert pyproject["project"]["version"] == version.FALLBACK
    assert version.version() == importlib.metadata.version("goalassign") == version.__version__
    assert goalassign.__version__ == version.__version__


def test_importing_the_package_does_not_read_the_metadata() -> None:
    """``importlib.metadata`` (slower to import than the interpreter starts) is loaded on first use of
    the version only."""
    import subprocess

    code = ("import sys, goalassign, goalassign.version, goalassign.cli; "
            "before = 'importlib.metadata' in sys.modules; v = goalassign.__version__; "
            "print(before, 'importlib.metadata' in sys.modules, v)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out[:2] == ["False", "True"] and out[2]
