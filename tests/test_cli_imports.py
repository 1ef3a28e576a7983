"""The CLI starts without the heavy libraries: they are imported by the commands that use them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

HEAVY = ("scipy", "numba", "matplotlib", "openai", "jinja2", "pyarrow", "pydantic", "numpy")


def _modules(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", f"{code}; import sys, json; print(json.dumps(sorted(sys.modules)))"],
                         capture_output=True, text=True, check=True)
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def _heavy(modules: set[str]) -> set[str]:
    return {m for m in modules if m.split(".")[0] in HEAVY}


def test_importing_the_cli_imports_no_heavy_module() -> None:
    mods = _modules("import goalassign.cli")
    assert "goalassign.cli.core" in mods and "click" in mods  # every command is registered
    assert not _heavy(mods)


@pytest.mark.parametrize("args", [["--version"], ["--help"], ["simulate", "--help"], ["generate", "--help"]])
def test_version_and_help_import_no_heavy_module(args: list[str]) -> None:
    code = ("import contextlib, io; from goalassign.cli import cli\n"
            "with contextlib.redirect_stdout(io.StringIO()) as buf:\n"
            f"    cli.main(args={args!r}, prog_name='goalassign', standalone_mode=False)\n"
            "assert buf.getvalue()")
    heavy = _heavy(_modules(code))
    if args[0].startswith("-"):
        assert not heavy
    else:  # a command's --help lists policy or preset names, defined next to their pydantic models
        assert not {m for m in heavy if m.split(".")[0] not in ("pydantic", "numpy")}


def test_package_reexports_are_lazy_and_complete() -> None:
    assert not _heavy(_modules("import goalassign"))
    import goalassign

    for name in goalassign.__all__:
        assert getattr(goalassign, name) is not None
    import goalassign.generate  # the submodule of the same name leaves the function in place

    assert callable(goalassign.generate) and goalassign.generate("paper", count=1, seed=0).scenarios


def test_solvers_and_a_small_solve_load_neither_numba_nor_scipy(tmp_path: Path) -> None:
    """`goalassign solve` on a paper world runs in numpy and plain Python: numba and scipy.optimize stay unloaded
    (loading them is most of a small solve's time); a large world loads numba only."""
    assert not {m for m in _heavy(_modules("import goalassign.solvers")) if m.split(".")[0] != "numpy"}
    from goalassign.generate import generate
    from goalassign.world import save_scenario

    small = save_scenario(generate("paper", 1, seed=0).scenarios[0], tmp_path / "small.yaml")
    big = save_scenario(generate("warehouse-64", 1, seed=0).scenarios[0], tmp_path / "big.json")
    run = ("import contextlib, io; from goalassign.cli import cli\n"
           "with contextlib.redirect_stdout(io.StringIO()) as buf:\n"
           "    cli.main(args=['solve', {path!r}, '--solver', {solver!r}, '--json'], prog_name='goalassign',"
           " standalone_mode=False)\n"
           "import json as j; assert j.loads(buf.getvalue())['feasible']")
    for solver in ("optimal", "min-sum"):
        mods = _modules(run.format(path=str(small), solver=solver))
        assert "goalassign.solvers" in mods and "goalassign.distance" in mods
        assert not {m for m in mods if m.split(".")[0] in ("numba", "llvmlite", "pydantic")}, solver
        assert not {m for m in mods if m.startswith(("scipy.optimize", "scipy.sparse"))}, solver
    for solver in ("optimal", "min-sum"):  # a large world: numba, but still no scipy.optimize (the LSA is ours)
        mods = _modules(run.format(path=str(big), solver=solver))
        assert "numba" in mods and "scipy.optimize" not in mods, solver


def test_version_of_a_source_tree_never_installed(monkeypatch: pytest.MonkeyPatch) -> None:
    """Without the package's metadata (a source tree on PYTHONPATH), --version prints the source tree's
    version instead of a traceback."""
    from importlib import metadata

    from click.testing import CliRunner

    from goalassign import version as version_module
    from goalassign.cli import cli

    def missing(name: str) -> str:
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(metadata, "version", missing)
    version_module.version.cache_clear()
    try:
        result = CliRunner().invoke(cli, ["--version"])
    finally:
        version_module.version.cache_clear()
    assert result.exit_code == 0 and result.output == f"goalassign, version {version_module.FALLBACK}\n"
