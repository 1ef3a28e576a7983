"""goalassign: decentralized multi-agent goal assignment on grids.

The data flows one way: world -> distances -> rankings -> protocol -> execution
-> records -> report. The most used pieces are re-exported here::

    from goalassign import generate, Distances, optimal, run_strategy

The re-exports are imported on first use (module ``__getattr__``), so that
``import goalassign`` (and the CLI's start) does not pay for numpy, pydantic,
scipy or numba before a command needs them.
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .distance import UNREACHABLE, Distances, distance_fields
    from .execution import EpisodeResult, run_episode, run_strategy
    from .generate import PRESETS, GeneratorSpec, generate
    from .protocol import serial_dictatorship
    from .runtime import Runtime
    from .solvers import Assignment, brute_force, min_sum, optimal
    from .spec import StrategySpec
    from .version import __version__
    from .world import Scenario, ScenarioError, goal_label, load_scenario, save_scenario


#: Re-exported name -> the submodule that defines it.
_EXPORTS: dict[str, str] = {
    **dict.fromkeys(("UNREACHABLE", "Distances", "distance_fields"), "distance"),
    **dict.fromkeys(("PRESETS", "GeneratorSpec", "generate"), "generate"),
    "serial_dictatorship": "protocol",
    "Runtime": "runtime",
    **dict.fromkeys(("EpisodeResult", "run_episode", "run_strategy"), "execution"),
    **dict.fromkeys(("Assignment", "brute_force", "min_sum", "optimal"), "solvers"),
    "StrategySpec": "spec",
    **dict.fromkeys(("Scenario", "ScenarioError", "goal_label", "load_scenario", "save_scenario"), "world"),
    "__version__": "version",  # read from the package metadata on first use
}


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    setattr(sys.modules[__name__], name, value)
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})


class _Package(types.ModuleType):
    """The package's module type: ``goalassign.generate`` stays the function.

    Importing the submodule ``goalassign.generate`` sets the package attribute of
    that name to the module; the re-export (the function) keeps it, as with the
    eager imports this package had before.
    """

    def __setattr__(self, name: str, value: object) -> None:
        if isinstance(value, types.ModuleType) and _EXPORTS.get(name) == name:
            value = getattr(value, name)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package


__all__ = [
    "UNREACHABLE", "Assignment", "Runtime", "Distances", "EpisodeResult", "GeneratorSpec", "PRESETS",
    "Scenario", "ScenarioError", "StrategySpec", "brute_force", "distance_fields", "generate",
    "goal_label", "load_scenario", "min_sum", "optimal", "run_episode", "run_strategy",
    "save_scenario", "serial_dictatorship", "__version__",
]
