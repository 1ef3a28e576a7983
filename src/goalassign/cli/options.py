"""Options shared by several commands: strategy options, bounded numbers, outputs and scenario inputs.

The strategy options (:data:`run_options`, :data:`llm_options`) are generated from
:data:`goalassign.vocab.STRATEGY_OPTIONS`, the table :class:`goalassign.spec.StrategySpec`
builds its fields from: the same help, default, choices and bounds, written once, and
no pydantic at the CLI's start. Every number a command takes has a two-ended range
that click checks (:func:`int_range`, :func:`float_range`, which refuses ``nan`` and
``inf``); worker counts are capped at the cores and the work (:func:`cap_workers`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, get_args

import click

from .. import vocab
from ..errors import InputError
from ..worldlimits import MAX_AGENTS

if TYPE_CHECKING:
    from pydantic import ValidationError

    from ..runtime import Runtime
    from ..spec import StrategySpec
    from ..world import Scenario

F = Callable[..., Any]


class LazyChoice(click.Choice):  # type: ignore[type-arg,unused-ignore]
    """A :class:`click.Choice` whose choices come from ``load()``, called when first needed.

    Lets an option offer names defined by a library module (policies, presets)
    without importing that module when the CLI starts.
    """

    def __init__(self, load: Callable[[], Sequence[str]]) -> None:
        self._load = load
        self._choices: tuple[str, ...] | None = None
        super().__init__((), case_sensitive=True)

    @property  # type: ignore[override,unused-ignore]
    def choices(self) -> tuple[str, ...]:
        if self._choices is None:
            self._choices = tuple(self._load())
        return self._choices

    @choices.setter
    def choices(self, value: Sequence[str]) -> None:
        self._choices = tuple(value) if value else None


def policy_names() -> tuple[str, ...]:
    """Every policy name (:data:`goalassign.vocab.PolicyName`)."""
    return get_args(vocab.PolicyName)


def stack_options(*decorators: Callable[[F], F]) -> Callable[[F], F]:
    """One decorator applying ``decorators`` in the order written (a group of click options shared by commands)."""

    def apply(fn: F) -> F:
        for dec in reversed(decorators):
            fn = dec(fn)
        return fn

    return apply


class FiniteFloatRange(click.FloatRange):
    """A :class:`click.FloatRange` that refuses ``nan`` and ``inf`` (which compare as inside any range)."""

    name = "float range"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        rv = super().convert(value, param, ctx)
        if not math.isfinite(rv):
            self.fail(f"{value!r} is not a finite number.", param, ctx)
        return rv


class FloatOrWords(FiniteFloatRange):
    """A finite, bounded float or one of a few words (``--temperature server-default``)."""

    def __init__(self, words: tuple[str, ...], lo: float | None, hi: float | None, *, min_open: bool = False) -> None:
        super().__init__(lo, hi, min_open=min_open)
        self.words = words

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        if isinstance(value, str) and value in self.words:
            return value
        return super().convert(value, param, ctx)


class NonEmpty(click.ParamType):
    """A string option that may not be empty (an empty path or name would silently mean the default)."""

    name = "text"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        if isinstance(value, str) and not value.strip():
            self.fail("may not be empty.", param, ctx)
        return value


def int_range(lo: int | None = None, hi: int | None = None) -> click.IntRange:
    """A :class:`click.IntRange` (both ends included), shown in help as ``lo<=x<=hi``."""
    return click.IntRange(lo, hi)


def float_range(lo: float | None = None, hi: float | None = None, *, min_open: bool = False,
                max_open: bool = False) -> FiniteFloatRange:
    """A finite :class:`click.FloatRange`."""
    return FiniteFloatRange(lo, hi, min_open=min_open, max_open=max_open)


#: Seeds of worlds and episodes: ``0 <= x <= 2**63 - 1`` (what SQLite stores).
SEED = click.IntRange(0, vocab.MAX_SEED)
#: The most worlds one command generates or benches (as an experiment's ``worlds.count``).
MAX_WORLDS = vocab.MAX_WORLDS
#: Worker processes: a command uses at most one per unit of work and per core (:func:`cap_workers`).
WORKERS = click.IntRange(1, 1024)


def cap_workers(workers: int | None, work: int | None = None) -> int | None:
    """``workers`` capped at the cores of this machine and at ``work`` (the units there are to share out);
    None stays None (the command's default)."""
    import os

    if workers is None:
        return None
    return max(1, min(workers, os.cpu_count() or 1, work if work is not None else workers))


def _param_type(info: vocab.OptionInfo) -> Any:
    """The click type of a strategy option (:class:`goalassign.vocab.OptionInfo`): its choices or bounds."""
    if info.kind == "choice":
        return click.Choice(info.choices)
    if info.kind == "int":
        return int_range(None if info.ge is None else int(info.ge), None if info.le is None else int(info.le))
    if info.kind == "float":
        lo = info.ge if info.ge is not None else info.gt
        if info.words:
            return FloatOrWords(info.words, lo, info.le, min_open=info.gt is not None)
        return float_range(lo, info.le, min_open=info.gt is not None)
    if info.kind == "path":
        return click.Path(dir_okay=False)
    return NonEmpty()


def spec_option(name: str) -> Callable[[F], F]:
    """The click option of :class:`~goalassign.spec.StrategySpec` field ``name``, generated from
    :data:`goalassign.vocab.STRATEGY_OPTIONS`: the same help, default, bounds and choices as the spec.

    Its parsed default is always None (the spec applies its own default), except for fields whose spec
    default is set (``--protocol one-round``), which click shows and passes as given.
    """
    info = vocab.STRATEGY_OPTIONS[name]
    flag = info.cli or "--" + name.replace("_", "-")
    if info.kind == "bool":
        decls = [flag if info.flag_only or "/" in flag else f"{flag}/--no-{flag[2:]}"]
        kw: dict[str, Any] = {"is_flag": True} if info.flag_only else {}
        return click.option(*decls, name, default=None, help=info.described(), **kw)
    return click.option(flag, name, type=_param_type(info), default=info.default, help=info.described())


def _group(group: str) -> Callable[[F], F]:
    names = [n for n, o in vocab.STRATEGY_OPTIONS.items() if o.group == group and o.cli != ""]
    return stack_options(*(spec_option(n) for n in names))


#: Options of how a strategy runs (all policies), generated from the spec's field table.
run_options = _group("run")

#: Options of LLM strategies (ignored unless the policy is llm), generated from the spec's field table.
llm_options = _group("llm")


#: Where LLM strategies cache and record (these never change results).
runtime_options = stack_options(
    click.option("--dry-run", is_flag=True,
                 help="LLM strategies build every prompt (and image) but call no model: simulate prints "
                      "the t=0 prompts; answers are the distance order, recorded as fallback."),
    click.option("--no-cache", is_flag=True, help="Bypass the LLM answer cache (neither read nor write)."),
    click.option("--cache", "cache_path", type=click.Path(dir_okay=False), default=None,
                 help="LLM answer cache (SQLite). [default: $GOALASSIGN_CACHE or ~/.cache/goalassign/llm-cache.sqlite]"),
    click.option("--records", "records_dir", type=click.Path(file_okay=False), default=None,
                 help="Write every LLM call here: one JSONL file per episode, images once under images/."),
    click.option("--prices", type=click.Path(dir_okay=False, exists=True), default=None,
                 help="YAML price table for cost_usd (model: {input: USD, output: USD} per 1M tokens). "
                      "[default: $GOALASSIGN_PRICES, else built-in OpenAI list prices]"),
)


def build_runtime(opts: dict[str, Any]) -> Runtime:
    """Pop the :data:`runtime_options` from ``opts`` and build the :class:`Runtime`."""
    import os

    from ..runtime import Runtime, terminal_progress

    prices = opts.pop("prices", None)
    if prices:
        from ..llm.pricing import ENV, load_prices

        load_prices(prices)  # a bad file fails now, with its name
        os.environ[ENV] = str(Path(prices).resolve())  # policies (and workers) read it from there
    from ..fileio import check_output

    cache = opts.pop("cache_path", None)
    records = opts.pop("records_dir", None)
    # Outputs are checked before any work: an empty path, a device, a read-only or full disk is one line now.
    return Runtime(
        cache_path=None if cache is None else check_output(cache, what="--cache"),
        use_cache=not opts.pop("no_cache", False),
        records_dir=None if records is None else check_output(records, folder=True, what="--records"),
        dry_run=bool(opts.pop("dry_run", False)),
        calls=terminal_progress(),  # on a terminal, a line of model calls every few seconds
    )


def build_spec(policy: str, **opts: Any) -> StrategySpec:
    """A :class:`StrategySpec` from CLI options (unknown or None options are dropped)."""
    from pydantic import ValidationError

    from ..spec import LLM_FIELDS, StrategySpec

    fields = set(StrategySpec.model_fields)
    data: dict[str, Any] = {k: v for k, v in opts.items() if k in fields and v is not None}
    data["policy"] = policy
    if policy != "llm":
        for f in LLM_FIELDS:
            data.pop(f, None)
    try:
        return StrategySpec(**data)
    except ValidationError as exc:
        raise InputError(first_error(exc)) from None


def first_error(exc: ValidationError) -> str:
    """The first error of a pydantic validation as one line, ``field: message`` (for an InputError)."""
    err = exc.errors()[0]
    where = ".".join(str(x) for x in err.get("loc", ()))
    msg = str(err.get("msg", "invalid value")).removeprefix("Value error, ")
    if err.get("type") == "string_too_short" and (err.get("ctx") or {}).get("min_length") == 1:
        msg = "may not be empty (leave the option out for the default)"
    return f"{where}: {msg}" if where else msg


def parse_policies(text: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    if not names:
        raise click.BadParameter("give at least one strategy")
    for n in names:
        if n not in policy_names():
            raise click.BadParameter(f"unknown strategy {n!r}; choose from {', '.join(policy_names())}")
    if len(set(names)) != len(names):
        # Rows are summarised by strategy name: a repeated one would pool both runs into one row.
        raise click.BadParameter(f"a strategy is named twice in {text!r}")
    return names


#: --map/--scen/--agents: read MovingAI benchmark files instead of scenario files.
map_options = stack_options(
    click.option("--map", "map_file", type=click.Path(dir_okay=False), default=None,
                 help="MovingAI .map file (with --scen and --agents) instead of scenario files."),
    click.option("--scen", "scen_file", type=click.Path(dir_okay=False), default=None,
                 help="MovingAI .scen file: its first K lines become the K agents and goals."),
    click.option("--agents", "n_agents", type=int_range(1, MAX_AGENTS), default=None,
                 help="K, the number of agents taken from --scen."),
)


def _load_one(path: str) -> Scenario:
    """One scenario file, or a LoRR problem (only a ``.json`` file can be one: the LoRR reader, and the
    MovingAI parser it uses, are imported for those alone)."""
    from ..world import load_scenario

    if Path(path).suffix.lower() == ".json":
        from ..lorr import is_lorr_problem, load_lorr

        if is_lorr_problem(path):
            return load_lorr(path)
    return load_scenario(path)


def load_inputs(files: tuple[str, ...], map_file: str | None = None, scen_file: str | None = None,
                n_agents: int | None = None) -> list[tuple[str, Scenario]]:
    """Scenarios from files (a LoRR problem .json gives its one-shot world, goalassign.lorr) and/or a MovingAI
    map+scen pair, each with its display name."""
    out: list[tuple[str, Scenario]] = [(f, _load_one(f)) for f in files]
    if map_file or scen_file:
        if not (map_file and scen_file and n_agents):
            raise InputError("--map, --scen and --agents go together")
        from ..movingai import load_movingai

        out.append((f"{map_file}+{Path(scen_file).name}", load_movingai(map_file, scen_file, n_agents)))
    if not out:
        raise click.UsageError("give at least one scenario FILE (or --map/--scen/--agents)")
    return out
