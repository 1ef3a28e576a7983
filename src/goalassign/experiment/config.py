"""Experiment files: which worlds, which strategies, how many trials, where results go.

An experiment file is YAML (or JSON) validated by :class:`Experiment`::

    worlds: {preset: paper, count: 100, seed: 0}        # or {dir: path/to/scenarios}
    strategies:
      - {name: optimal, policy: optimal, execution: static}
      - {name: greedy, policy: greedy, ranking: every-step}
      - {name: gpt41, policy: llm, backend: openai, model: gpt-4.1, distances: true}
    trials: 1
    out: runs/example

Every strategy entry is a :class:`~goalassign.spec.StrategySpec` (its options
decide its results and fingerprint) plus a few experiment-only keys that
decide *where and whether* it runs: ``worlds`` (a per-strategy limit),
``fallback`` (what to do when its model is not reachable: no API key, no
endpoint) and ``base_url_env`` (read the endpoint from an environment variable).
:func:`resolve_plan` turns an experiment into concrete strategies for this
machine and says, in notes, which fallbacks and limits were applied.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ..errors import InputError
from ..fileio import clip, read_data
from ..generate import PRESETS, GeneratorSpec
from ..llm.backends import DEFAULT_API_KEY_ENV, capabilities, public_url, resolve_backend
from ..spec import LLM_FIELDS, StrategySpec
from ..vocab import MAX_SEED, MAX_TRIALS, MAX_WORLDS, Execution, FallbackAction, RecordSteps
from ..world import Scenario, load_scenario
from ..worldlimits import MAX_AGENTS

#: Model the embedded llama-cpp backend runs when a strategy names none.
EMBEDDED_MODEL = "SmolLM2-135M-Instruct (llama-cpp)"


def _not_empty(v: Any) -> Any:
    """A path field's value, unless it is an empty string (which would silently mean the current folder)."""
    if isinstance(v, str) and not v.strip():
        raise ValueError("the path is empty (give a folder, or leave the key out for the default)")
    return v


#: The most team sizes one problem of ``worlds.problems`` runs at.
MAX_TEAMS = 64


class Problem(BaseModel):
    """One task-pool problem of ``worlds.problems``: a file, run at its own team size or at several."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    file: Path = Field(description="A LoRR problem .json (mapFile, agentFile, taskFile) or a scenario file with "
                       "a task list (meta.lifelong); relative paths are relative to the experiment file.")
    teams: list[Annotated[int, Field(ge=1, le=MAX_AGENTS, strict=True)]] | None = Field(
        None, min_length=1, max_length=MAX_TEAMS,
        description="LoRR problems only: run at these team sizes (the first N agents of the agents file, the pool "
        "numTasksReveal x N), each its own world <stem>-t<N>. Default: the file's teamSize, world <stem>.")

    @field_validator("file", mode="before")
    @classmethod
    def _file_given(cls, v: Any) -> Any:
        return _not_empty(v)

    @field_validator("teams")
    @classmethod
    def _distinct(cls, v: list[int] | None) -> list[int] | None:
        if v is not None and len(set(v)) != len(v):
            raise ValueError(f"a team size is given twice in {v}")
        return v


class Worlds(BaseModel):
    """The worlds every strategy runs on: generated from a preset, read from a folder, or task-pool problems."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    preset: str | None = Field(
        None, description="Generator preset, one of goalassign.generate.PRESETS (paper: N=20, k in 2..6, "
        "15..30 obstacles; paper-large, dense, ...). Give this or 'dir'."
    )
    count: int = Field(100, ge=1, le=MAX_WORLDS, strict=True, description="Number of generated worlds (preset only).")
    seed: int = Field(0, ge=0, le=MAX_SEED, strict=True, description="World i is generated from (seed, i), the same on every machine.")
    overrides: dict[str, Any] = Field(
        default_factory=dict,
        description="GeneratorSpec fields replacing the preset's, e.g. {agents: [2, 4], size: 16}.",
    )
    dir: Path | None = Field(
        None, description="Folder of scenario files (.yaml/.yml/.json), used instead of a preset; "
        "relative paths are relative to the experiment file."
    )
    problems: list[Problem] | None = Field(
        None, min_length=1, description="Task-pool problems (LoRR problem .json files, or scenarios with a task "
        "list), each at its own team size or at its 'teams'; used instead of a preset or a folder."
    )
    subset: list[str] | None = Field(
        None, description="Only these world ids (generated worlds are named w00000, w00001, ...; "
        "files by their stem)."
    )
    first: int | None = Field(None, ge=1, le=MAX_WORLDS, strict=True, description="Only the first N worlds (after 'subset').")

    @field_validator("dir", mode="before")
    @classmethod
    def _dir_given(cls, v: Any) -> Any:
        return _not_empty(v)

    @field_validator("preset")
    @classmethod
    def _known_preset(cls, v: str | None) -> str | None:
        if v is not None and v not in PRESETS:
            raise ValueError(f"unknown preset {v!r}; choose from {', '.join(PRESETS)}")
        return v

    @model_validator(mode="after")
    def _one_source(self) -> Worlds:
        if sum(x is not None for x in (self.preset, self.dir, self.problems)) != 1:
            raise ValueError("give exactly one of 'preset', 'dir' or 'problems'")
        if self.preset is None and self.overrides:
            raise ValueError("'overrides' applies only to 'preset'")
        if self.preset is not None:
            self.generator()  # validate overrides now
        return self

    def generator(self) -> GeneratorSpec:
        assert self.preset is not None
        base = PRESETS[self.preset].model_dump()
        try:
            return GeneratorSpec.model_validate({**base, **self.overrides})
        except ValidationError as exc:
            err = exc.errors()[0]
            where = ".".join(str(x) for x in err.get("loc", ()))
            raise ValueError(f"overrides{'.' + where if where else ''}: {err.get('msg')}") from None


class Fallback(BaseModel):
    """What an LLM strategy does when the model it names cannot be reached here.

    A model is unreachable when the ``openai`` backend has no ``base_url`` and the API key
    variable (``api_key_env``, default OPENAI_API_KEY) is unset, when ``base_url_env`` is
    unset, or when a variable of ``requires_env`` is unset.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    action: FallbackAction = Field(
        "swap", description="'swap': run with the options in 'set' instead (the report shows the model "
        "actually used); 'skip': leave the row out with a note; 'error': stop with an error."
    )
    set: dict[str, Any] = Field(
        default_factory=lambda: {"backend": "llama-cpp", "base_url": None, "model": None,
                                 "api_key_env": None, "image": False, "template": "compact"},
        description="StrategySpec options replacing the strategy's on 'swap' (null removes an option). "
        "Default: the embedded llama-cpp model (SmolLM2-135M), compact template, no image.",
    )
    worlds: int | None = Field(
        None, ge=1, le=MAX_WORLDS, strict=True, description="Run the swapped strategy on only the first N worlds "
        "(the embedded model takes seconds per call). Lifted by --full."
    )
    subset: list[str] | None = Field(
        None, description="Run the swapped strategy on only these world ids (e.g. a few small worlds). "
        "Lifted by --full."
    )


#: Keys of a strategy entry that belong to the experiment, not to the StrategySpec.
ENTRY_KEYS = ("worlds", "fallback", "base_url_env", "requires_env", "notes")


class StrategyEntry(BaseModel):
    """One row of the experiment: a StrategySpec plus where and whether it runs."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    spec: StrategySpec = Field(description="The strategy (every StrategySpec option, name required).")
    worlds: int | None = Field(
        None, ge=1, le=MAX_WORLDS, strict=True, description="Run this strategy on only the first N worlds. Lifted by "
        "--full."
    )
    fallback: Fallback | None = Field(
        None, description="LLM strategies: what to do when the model is unreachable "
        "(default: the experiment's 'fallback')."
    )
    base_url_env: str | None = Field(
        None, description="LLM strategies: read base_url from this environment variable "
        "(e.g. LLAVA_BASE_URL); unset means the model is unreachable."
    )
    requires_env: list[str] = Field(
        default_factory=list, description="Environment variables that must be set for the model to be reachable."
    )
    notes: str | None = Field(None, description="Free text shown in the report beside this row.")

    @model_validator(mode="before")
    @classmethod
    def _split(cls, data: Any) -> Any:
        if isinstance(data, dict) and "spec" not in data:
            data = dict(data)
            extra = {k: data.pop(k) for k in ENTRY_KEYS if k in data}
            return {"spec": data, **extra}
        return data

    @model_validator(mode="after")
    def _check(self) -> StrategyEntry:
        if not self.spec.name:
            raise ValueError("every strategy needs a 'name' (its row in the report and its key in the store)")
        if self.spec.policy != "llm" and (self.fallback or self.base_url_env or self.requires_env):
            raise ValueError("'fallback', 'base_url_env' and 'requires_env' apply only to policy 'llm'")
        return self

    @property
    def name(self) -> str:
        return self.spec.display_name


class Experiment(BaseModel):
    """An experiment: strategies x worlds x trials, stored in one results folder."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    title: str | None = Field(None, description="Title of the report.")
    description: str | None = Field(None, description="Free text shown at the top of the report.")
    worlds: Worlds = Field(description="The worlds: {preset, count, seed} or {dir}.")
    strategies: list[StrategyEntry] = Field(min_length=1, description="The rows of the table, in order.")
    trials: int = Field(1, ge=1, le=MAX_TRIALS, strict=True, description="Runs of every strategy on every world "
                        "(trial t of a stochastic policy uses its own seed).")
    seed: int | None = Field(
        None, ge=0, le=MAX_SEED, strict=True, description="Seed of stochastic policies (random, and LLM sampling "
        "unless a strategy sets llm_seed): episode seeds derive from (seed, world index, trial); default: the "
        "worlds' seed."
    )
    execution: Execution | None = Field(
        None, description="Execution model of strategies that do not name one "
        "(default: each policy's own: static for optimal/min-sum/random, reference otherwise)."
    )
    out: Path = Field(Path("runs/experiment"), description="Results folder (store, report, exports); "
                      "relative paths are relative to the working directory.")
    llm_worlds: int | None = Field(
        None, ge=1, le=MAX_WORLDS, strict=True, description="Run every LLM strategy on only the first N worlds "
        "(a strategy's own 'worlds' wins). Lifted by --full."
    )
    llm_concurrency: int = Field(2, ge=1, le=64, strict=True, description="LLM episodes run at once (threads); "
                                 "each LLM policy parallelises the agents of a step itself.")
    fallback: Fallback = Field(
        default_factory=Fallback, description="Default 'fallback' of LLM strategies whose model is unreachable."
    )
    llm_cache: Path | None = Field(
        None, description="SQLite cache of model calls (default: <out>/llm-cache.sqlite); a re-run "
        "answers from it without calling the model."
    )
    record_steps: RecordSteps = Field(
        "llm", description="Store per-step rankings/targets (and LLM reasoning) for replay: "
        "LLM strategies only, all strategies, or none."
    )

    @field_validator("out", "llm_cache", mode="before")
    @classmethod
    def _path_given(cls, v: Any) -> Any:
        return _not_empty(v)

    @model_validator(mode="after")
    def _unique(self) -> Experiment:
        seen: set[str] = set()
        for e in self.strategies:
            if e.name in seen:
                raise ValueError(f"strategy name {e.name!r} is used twice")
            seen.add(e.name)
        return self


def _fmt_error(exc: ValidationError) -> str:
    err = exc.errors()[0]
    loc = list(err.get("loc", ()))
    # Say "strategies[2].model" rather than "strategies.2.spec.model".
    parts: list[str] = []
    for x in loc:
        if x == "spec" or (isinstance(x, str) and x.startswith("function-")):
            continue
        if isinstance(x, int):
            parts[-1:] = [f"{parts[-1]}[{x}]" if parts else f"[{x}]"]
        else:
            parts.append(str(x))
    where = ".".join(parts)
    msg = str(err.get("msg", "invalid value")).removeprefix("Value error, ")
    if err.get("type") == "extra_forbidden":
        msg = "unknown field"
    elif err.get("type") == "literal_error":
        msg = msg.replace("Input should be", "should be")
    elif err.get("type") == "string_too_short" and (err.get("ctx") or {}).get("min_length") == 1:
        msg = "may not be empty (leave the key out for the default)"
    msg = clip(msg, 200)  # a validator may quote the value (an unknown preset of 8 MB)
    return f"{clip(where, 80)}: {msg}" if where else msg


def parse_experiment(data: Any, source: str | Path | None = None) -> Experiment:
    """Validate a mapping (raises :class:`InputError` naming the source and the field)."""
    if not isinstance(data, dict):
        raise InputError("an experiment file must be a mapping with 'worlds' and 'strategies'", source)
    try:
        exp = Experiment.model_validate(data)
    except ValidationError as exc:
        raise InputError(_fmt_error(exc), source) from None
    if source is not None and exp.worlds.dir is not None and not exp.worlds.dir.is_absolute():
        worlds = exp.worlds.model_copy(update={"dir": Path(source).parent / exp.worlds.dir})
        exp = exp.model_copy(update={"worlds": worlds})
    if source is not None and exp.worlds.problems is not None:
        base = Path(source).parent
        problems = [p if p.file.is_absolute() else p.model_copy(update={"file": base / p.file})
                    for p in exp.worlds.problems]
        exp = exp.model_copy(update={"worlds": exp.worlds.model_copy(update={"problems": problems})})
    return exp


def load_world_file(path: Path, team: int | None = None) -> Scenario:
    """One world file of ``worlds.dir`` or ``worlds.problems``: a scenario, or a LoRR problem .json (its
    scenario with the task list, at ``team`` agents when given; a team for a scenario file is refused)."""
    if path.suffix.lower() == ".json":
        from ..lorr import is_lorr_problem, load_lorr

        if is_lorr_problem(path):
            return load_lorr(path, team)
    if team is not None:
        raise InputError("worlds.problems: 'teams' applies to a LoRR problem .json (a scenario has its own agents)",
                         path)
    return load_scenario(path)


def problem_worlds(problems: list[Problem]) -> list[tuple[str, Scenario]]:
    """The worlds of ``worlds.problems``, in order, each with its id (``<stem>``, or ``<stem>-t<N>`` per team
    size); every one must have a task list, and no two the same id."""
    from ..tasks import task_set

    out: list[tuple[str, Scenario]] = []
    seen: set[str] = set()
    for p in problems:
        if not p.file.is_file():
            raise InputError("worlds.problems: no such file", p.file)
        teams: list[int | None] = list(p.teams) if p.teams else [None]
        for team in teams:
            wid = p.file.stem if team is None else f"{p.file.stem}-t{team}"
            if wid in seen:
                raise InputError(f"worlds.problems: world {wid!r} is given twice", p.file)
            seen.add(wid)
            sc = load_world_file(p.file, team)
            if task_set(sc, p.file) is None:
                raise InputError("worlds.problems: the scenario has no task list (meta.lifelong)", p.file)
            out.append((wid, sc))
    return out


def load_experiment(path: str | Path) -> Experiment:
    """Read and validate an experiment file (raises :class:`InputError`: one line, file and field)."""
    p = Path(path)
    return parse_experiment(read_data(p), p)


def experiment_hash(exp: Experiment) -> str:
    """Hash of the experiment as validated, credentials in URLs masked (they do not change results)."""
    from ..redact import mask_text

    blob = mask_text(exp.model_dump_json())
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# --------------------------------------------------------------------------- plan


@dataclass
class PlannedStrategy:
    """A strategy as it will run on this machine."""

    name: str
    spec: StrategySpec  # after fallback / env substitution / default execution
    configured: StrategySpec  # as written in the file
    worlds: int | None  # limit (first N worlds), None = all
    position: int
    model_used: str
    fallback: bool = False
    skipped: bool = False
    note: str = ""
    subset: frozenset[str] | None = None  # only these world ids, None = all

    @property
    def is_llm(self) -> bool:
        return self.spec.policy == "llm"


@dataclass
class Plan:
    strategies: list[PlannedStrategy]
    notes: list[str] = field(default_factory=list)


def model_used(spec: StrategySpec) -> str:
    """The model a strategy actually calls ('-' for classical policies)."""
    if spec.policy != "llm":
        return "-"
    backend = resolve_backend(spec.backend, spec.base_url)
    if capabilities(backend).local:
        if spec.model_path:
            return f"{Path(spec.model_path).name} ({backend})"
        return spec.model or EMBEDDED_MODEL
    where = public_url(spec.base_url) if spec.base_url else "api.openai.com"  # no user:key@ or ?key=
    return f"{spec.model or '?'} ({backend} backend, {where})"


def _unreachable(entry: StrategyEntry, env: dict[str, str]) -> str | None:
    """Why the entry's model cannot be reached here, or None."""
    spec = entry.spec
    if spec.policy != "llm":
        return None
    missing = [v for v in entry.requires_env if not env.get(v)]
    if entry.base_url_env and not env.get(entry.base_url_env):
        missing.insert(0, entry.base_url_env)
    backend = resolve_backend(spec.backend, spec.base_url)
    if not capabilities(backend).local and not spec.base_url and not entry.base_url_env:
        key = spec.api_key_env or DEFAULT_API_KEY_ENV
        if not env.get(key):
            missing.insert(0, key)
    return f"{', '.join(dict.fromkeys(missing))} not set" if missing else None


def resolve_plan(exp: Experiment, *, full: bool = False, env: dict[str, str] | None = None) -> Plan:
    """Concrete strategies for this machine: env substitution, fallbacks, world limits."""
    env = dict(os.environ) if env is None else env
    plan = Plan([])
    for pos, entry in enumerate(exp.strategies):
        configured = entry.spec
        data = configured.model_dump(exclude_none=True)
        if exp.execution is not None and "execution" not in data:
            data["execution"] = exp.execution
        limit = entry.worlds if entry.worlds is not None else (exp.llm_worlds if configured.policy == "llm" else None)
        note = ""
        subset: frozenset[str] | None = None
        swapped = skipped = False
        why = _unreachable(entry, env)
        if why is None and entry.base_url_env:
            data["base_url"] = env[entry.base_url_env]
        if why is not None:
            fb = entry.fallback or exp.fallback
            if fb.action == "error":
                raise InputError(f"strategy {entry.name!r}: model unreachable ({why})")
            if fb.action == "skip":
                skipped = True
                note = f"skipped: {why}"
            else:
                for key, value in fb.set.items():
                    if key in ("name", "policy"):
                        raise InputError(f"strategy {entry.name!r}: fallback.set may not change {key!r}")
                    if value is None:
                        data.pop(key, None)
                    else:
                        data[key] = value
                swapped = True
                if fb.worlds is not None:
                    limit = fb.worlds if limit is None else min(limit, fb.worlds)
                if fb.subset is not None:
                    subset = frozenset(fb.subset)
        try:
            spec = StrategySpec.model_validate(data)
        except ValidationError as exc:
            raise InputError(f"strategies[{pos}] ({entry.name}): {_fmt_error(exc)}") from None
        if full:
            limit = None
            subset = None
        if swapped:
            fb_set = (entry.fallback or exp.fallback).set
            opts = ", ".join(f"{k}={v}" for k, v in fb_set.items() if k in LLM_FIELDS and v is not None)
            note = f"{why}: configured {model_used(configured)}, ran {model_used(spec)} instead ({opts})"
            if subset is not None and not full:
                note += f" on worlds {', '.join(sorted(subset))}"
        if entry.notes:
            note = f"{note}; {entry.notes}" if note else entry.notes
        plan.strategies.append(PlannedStrategy(
            name=entry.name, spec=spec, configured=configured, worlds=limit, position=pos, subset=subset,
            model_used="(not run)" if skipped else model_used(spec), fallback=swapped, skipped=skipped, note=note,
        ))
    return plan
