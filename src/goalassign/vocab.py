"""The option vocabulary: every option's allowed values, and each policy's defaults.

One place for the words a strategy is written in, on the ground floor (it
imports nothing of goalassign and nothing heavy), so the spec, the simulator,
the CLI, the experiment files and the MAPF layer all offer the same choices::

    >>> from typing import get_args
    >>> get_args(Execution)
    ('reference', 'static', 'strict', 'mapf')

Each ``Literal`` has a tuple of its values beside it (``EXECUTIONS`` for
:data:`Execution`, ...), in the order help texts and reports list them.

Per-policy defaults (:data:`POLICY_DEFAULTS`) say how a strategy that does not
name a ranking or an execution runs, and whether its assignment is scored
statically (the max BFS distance of the t=0 assignment, as the paper scored
Optimal and Random) or on the executed makespan.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

#: Ranking policies (:mod:`goalassign.policies`).
PolicyName = Literal["optimal", "min-sum", "greedy", "random", "llm", "auction", "cbaa", "bottleneck"]
#: Rank at t=0 only, or re-rank every timestep.
RankingMode = Literal["once", "every-step"]
#: How targets become a makespan (:mod:`goalassign.simulate`).
Execution = Literal["reference", "static", "strict", "mapf"]
#: One round of serial dictatorship, or two with provisional choices broadcast first, or R rounds
#: of broadcast messages before the ranking (:mod:`goalassign.negotiation`).
ProtocolMode = Literal["one-round", "two-round", "negotiate"]
#: What an agent observes: everything, or its own row plus broadcasts.
Information = Literal["full", "restricted"]
#: Rank once, reference execution: what an agent whose target was claimed does.
LostTarget = Literal["stand", "walk"]
#: MAPF solvers of execution ``mapf`` (:mod:`goalassign.mapf`).
MapfSolver = Literal["lacam", "pibt", "cbs", "prioritized"]
#: LLM backends.
Backend = Literal["openai", "llama-cpp"]
#: Built-in prompt templates (a file path is accepted too).
TemplateName = Literal["paper", "informed", "compact"]
#: Structured-output modes of LLM calls.
Structured = Literal["json_schema", "json_object", "none"]
#: What an LLM answer with nothing usable becomes.
OnBadAnswer = Literal["distance", "random"]
#: Others' declared targets shown in an LLM prompt.
Others = Literal["none", "previous", "provisional"]
#: How a policy's ranking was obtained.
RankStatus = Literal["ok", "repaired", "fallback", "truncated"]
#: Where the experiment runner runs its episodes.
ExecutorName = Literal["process", "ray", "inline"]
#: The column a strategy is scored on (:mod:`goalassign.scoring`): the static makespan, the reference
#: simulation's (a paper row scored by simulation) or the executed one.
Column = Literal["static", "reference", "executed"]
#: Which strategies of an experiment store their per-step records.
RecordSteps = Literal["llm", "all", "none"]
#: What an experiment does with an LLM strategy whose model is unreachable.
FallbackAction = Literal["swap", "skip", "error"]
#: How an LLM agent's ranking is obtained: a generated answer, or the next-token probabilities of
#: the goal letters after "your first choice is goal" (:mod:`goalassign.llm.logprobs`).
RankingMethod = Literal["generate", "logprobs"]
#: Who picks each move of the reference execution: the BFS rule (the paper's) or the agent's language
#: model, under the same blocking, collision and finishing rules (:mod:`goalassign.navigation`).
Navigation = Literal["bfs", "llm"]
#: What one model call asked for (:class:`goalassign.llm.callrecord.ModelCall`): a ranking, a ranking
#: read from log-probabilities, a move (navigation ``llm``) or a negotiation message.
CallKind = Literal["rank", "logprobs", "move", "message"]

POLICY_NAMES: tuple[str, ...] = get_args(PolicyName)
RANKINGS: tuple[str, ...] = get_args(RankingMode)
EXECUTIONS: tuple[str, ...] = get_args(Execution)
PROTOCOLS: tuple[str, ...] = get_args(ProtocolMode)
INFORMATIONS: tuple[str, ...] = get_args(Information)
LOST_TARGETS: tuple[str, ...] = get_args(LostTarget)
MAPF_SOLVERS: tuple[str, ...] = get_args(MapfSolver)
BACKENDS: tuple[str, ...] = get_args(Backend)
TEMPLATE_NAMES: tuple[str, ...] = get_args(TemplateName)
STRUCTURED_MODES: tuple[str, ...] = get_args(Structured)
ON_BAD_ANSWER: tuple[str, ...] = get_args(OnBadAnswer)
OTHERS: tuple[str, ...] = get_args(Others)
#: Every :data:`RankStatus`, in the order records and reports count them.
RANK_STATUSES: tuple[str, ...] = get_args(RankStatus)
EXECUTORS: tuple[str, ...] = get_args(ExecutorName)
RANKING_METHODS: tuple[str, ...] = get_args(RankingMethod)
NAVIGATIONS: tuple[str, ...] = get_args(Navigation)
CALL_KINDS: tuple[str, ...] = get_args(CallKind)

#: Task streams of dynamic worlds (:mod:`goalassign.events`): the arrival rate (goals per step) when
#: none is given, the largest rate, and the most goals one stream may add.
DEFAULT_STREAM_RATE = 0.5
MAX_STREAM_RATE = 100.0
MAX_STREAM_GOALS = 10_000


@dataclass(frozen=True)
class PolicyDefaults:
    """How a policy runs when its strategy does not say."""

    ranking: RankingMode
    execution: Execution
    #: Scored on the static makespan (an assignment method) rather than the executed one.
    static_scoring: bool


#: Defaults of every policy. Assignment methods (the exact solvers, random, and the
#: decentralized protocols) are executed and scored statically; greedy and LLM agents
#: re-rank every step and are walked by the reference simulation.
POLICY_DEFAULTS: dict[str, PolicyDefaults] = {
    "optimal": PolicyDefaults("once", "static", True),
    "min-sum": PolicyDefaults("once", "static", True),
    "greedy": PolicyDefaults("every-step", "reference", False),
    "random": PolicyDefaults("once", "static", True),
    "llm": PolicyDefaults("every-step", "reference", False),
    "auction": PolicyDefaults("once", "static", True),
    "cbaa": PolicyDefaults("once", "static", True),
    "bottleneck": PolicyDefaults("once", "static", True),
}


def policy_defaults(policy: str) -> PolicyDefaults:
    """The :class:`PolicyDefaults` of ``policy`` (ValueError for an unknown name)."""
    try:
        return POLICY_DEFAULTS[policy]
    except KeyError:
        raise ValueError(f"unknown policy {policy!r}; choose from {', '.join(POLICY_NAMES)}") from None


def check(value: str, allowed: tuple[str, ...], what: str) -> None:
    """Raise ValueError unless ``value`` is one of ``allowed`` (``what``: the option's name)."""
    if value not in allowed:
        raise ValueError(f"unknown {what} {value!r}; choose from {', '.join(allowed)}")
