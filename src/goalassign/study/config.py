"""Study files: which worlds, which mode, how many participants, which conditions.

A study file is YAML (or JSON) validated by :class:`StudyConfig`::

    title: Pilot, planners
    mode: planner                       # or agent
    worlds: {preset: paper, count: 10, seed: 0}     # or {dir: path/to/scenarios}
    participants: 12
    seed: 0                             # world orders and condition assignment
    conditions:
      - {name: distances, distances: true}
      - {name: no-distances, distances: false}
    practice: true
    base_url: http://127.0.0.1:8765
    platform: prolific                  # prolific | mturk | none: the join link's parameters
    completion: {code: C0DE123, redirect: "https://app.prolific.com/submissions/complete?cc={code}"}
    decline: {code: NOCONSENT}
    consent: consent.md                 # Markdown, shown first (relative to the study file)
    comprehension:
      - {question: "Which agent gets its first choice?", options: ["agent 1", "the nearest agent"], answer: 0}
    attention_worlds: 1                 # worlds with one obvious best answer, mixed in, never scored

``goalassign study create`` accepts the same settings as flags. The worlds use
the experiment files' :class:`~goalassign.experiment.config.Worlds` (same ids:
generated worlds are ``w00000``, ``w00001``, ...; files are named by their
stem), so a study and an experiment on the same worlds can be reported together.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ..errors import InputError
from ..experiment.config import Worlds
from ..fileio import read_data
from ..vocab import MAX_PARTICIPANTS, MAX_STUDY_WORLDS

#: Largest number of worlds of one study (a participant sees each of them).
MAX_WORLDS = MAX_STUDY_WORLDS
#: Largest number of agents of a study world (the page lists one widget per agent / goal).
MAX_AGENTS = 26
#: The join link's parameters per platform: (participant id, study id, session id).
PLATFORM_PARAMS = {"prolific": ("PROLIFIC_PID", "STUDY_ID", "SESSION_ID"),
                   "mturk": ("workerId", "hitId", "assignmentId")}
_PARAM = r"^[A-Za-z_][A-Za-z0-9_.-]{0,63}$"
_CODE = r"^[A-Za-z0-9_-]{1,64}$"
_URL = r"^https?://[^\s<>\"']{1,2000}$"


class Condition(BaseModel):
    """What a participant is shown: the same options as an LLM row (``distances``, ``others``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,39}$",
                      description="Short name (letters, digits, '-', '_', '.'), used in the report row.")
    distances: bool = Field(True, description="Show the agent-goal distance table (as the LLM prompt does).")
    others: Literal["none", "declared"] = Field(
        "none", description="Agent mode: 'declared' also shows the first choices that the other agents "
        "of the same world and team have already submitted (the human analogue of provisional choices); "
        "'none' shows only their positions.")


class Exit(BaseModel):
    """Where a participant goes at the end (completion) or after declining consent."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    code: str | None = Field(None, pattern=_CODE, description="The code shown (letters, digits, '-', '_').")
    redirect: str | None = Field(None, pattern=_URL, description="An http(s) URL to send the participant to; "
                                 "'{code}' in it is replaced by the code.")

    def url(self) -> str | None:
        """The redirect with the code filled in, or None."""
        return None if self.redirect is None else self.redirect.replace("{code}", self.code or "")


class PlatformParams(BaseModel):
    """The names of the join link's query parameters (defaults: :data:`PLATFORM_PARAMS`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    pid: str = Field(pattern=_PARAM, description="The participant's platform id; the same id always gets the same slot.")
    study: str | None = Field(None, pattern=_PARAM, description="The platform's study id (stored, exported).")
    session: str | None = Field(None, pattern=_PARAM, description="The platform's session id (stored, exported).")


class Question(BaseModel):
    """A multiple-choice comprehension question; ``answer`` is the index of the right option."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    question: str = Field(min_length=1, max_length=500)
    options: list[str] = Field(min_length=2, max_length=10)
    answer: int = Field(ge=0)

    @model_validator(mode="after")
    def _check(self) -> Question:
        if self.answer >= len(self.options):
            raise ValueError(f"answer: {self.answer} is not an option index (0..{len(self.options) - 1})")
        if any(not o or len(o) > 200 for o in self.options):
            raise ValueError("options: each option has 1 to 200 characters")
        return self


class StudyConfig(BaseModel):
    """A whole study. Every field has a default except ``worlds``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    title: str = Field("goalassign study", max_length=200, description="Shown to participants and in the report.")
    mode: Literal["planner", "agent"] = Field(
        "planner", description="planner: one participant assigns every agent a goal (the paper's human study); "
        "agent: each participant plays one agent and ranks the goals, as an LLM agent does.")
    worlds: Worlds = Field(description="{preset, count, seed} or {dir}: as in experiment files.")
    participants: int = Field(2, ge=1, le=MAX_PARTICIPANTS, description="Number of participant links.")
    seed: int = Field(0, ge=0, description="Seeds each participant's world order and the condition assignment.")
    conditions: list[Condition] = Field(
        default_factory=lambda: [Condition(name="distances")],
        description="Conditions, assigned to participants in equal numbers (seeded order).")
    team_size: int | None = Field(
        None, ge=1, description="Agent mode: participants of one condition form teams of this size, and each "
        "world's agents are dealt to a team's members in turn. Default: one team per condition.")
    agents_per_participant: Literal["one", "all"] = Field(
        "one", description="Agent mode: 'all' lets each participant play every agent of a world, "
        "one after another (a team of one).")
    practice: bool = Field(True, description="Start with a practice world that is not scored.")
    shuffle_worlds: bool = Field(True, description="Seeded world order per participant (else file order).")
    max_steps: int = Field(100, ge=1, le=100_000, description="Step limit of the reference simulation.")
    base_url: str = Field("http://127.0.0.1:8765", pattern=_URL,
                          description="Address written into participants.csv and join.txt.")
    platform: Literal["none", "prolific", "mturk"] = Field(
        "none", description="The recruitment platform whose parameters the join link takes.")
    platform_params: PlatformParams | None = Field(
        None, description="The join link's parameter names (default: the platform's own).")
    completion: Exit = Field(default_factory=Exit, description="The code (and redirect) shown at the end.")
    decline: Exit = Field(default_factory=Exit, description="The code (and redirect) after declining consent.")
    consent: str | None = Field(None, description="A Markdown file shown first; absent: no consent step.")
    comprehension: list[Question] = Field(default_factory=list, max_length=20,
                                          description="Questions asked after the instructions.")
    attention_worlds: int = Field(0, ge=0, le=20, description="Attention-check worlds mixed into the order.")

    @model_validator(mode="after")
    def _check(self) -> StudyConfig:
        names = [c.name for c in self.conditions]
        if not names:
            raise ValueError("conditions: give at least one")
        if len(set(names)) != len(names):
            raise ValueError("conditions: names must be distinct")
        if self.mode == "planner" and any(c.others != "none" for c in self.conditions):
            raise ValueError("conditions: 'others' applies to agent mode only")
        return self

    def condition(self, name: str) -> Condition:
        return next(c for c in self.conditions if c.name == name)

    def params(self) -> PlatformParams | None:
        """The join link's parameter names, or None when there is no platform."""
        if self.platform_params is not None:
            return self.platform_params
        if self.platform == "none":
            return None
        pid, study, session = PLATFORM_PARAMS[self.platform]
        return PlatformParams(pid=pid, study=study, session=session)


def _fmt(exc: ValidationError) -> str:
    err = exc.errors()[0]
    where = ".".join(str(x) for x in err.get("loc", ()))
    msg = str(err.get("msg", "invalid value")).removeprefix("Value error, ")
    if err.get("type") == "extra_forbidden":
        msg = "unknown field"
    return f"{where}: {msg}" if where else msg


def parse_study(data: Any, source: str | Path | None = None) -> StudyConfig:
    """Validate a mapping (raises :class:`InputError` naming the source and the field)."""
    if not isinstance(data, dict):
        raise InputError("a study file must be a mapping with at least 'worlds'", source)
    try:
        cfg = StudyConfig.model_validate(data)
    except ValidationError as exc:
        raise InputError(_fmt(exc), source) from None
    w = cfg.worlds
    if source is not None and w.dir is not None and not w.dir.is_absolute():
        cfg = cfg.model_copy(update={"worlds": w.model_copy(update={"dir": Path(source).parent / w.dir})})
    if source is not None and cfg.consent and not Path(cfg.consent).is_absolute():
        cfg = cfg.model_copy(update={"consent": str(Path(source).parent / cfg.consent)})
    return cfg


def load_study_file(path: str | Path) -> StudyConfig:
    """Read and validate a study file (one-line :class:`InputError` on any problem)."""
    p = Path(path)
    return parse_study(read_data(p), p)
