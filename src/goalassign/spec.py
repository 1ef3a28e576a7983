"""Strategy specifications: a policy plus every option that changes its results.

One pydantic model serves the CLI flags, the experiment YAML files and the
results store. Two specs with the same options have the same
:meth:`StrategySpec.fingerprint`; changing any option that can change results
changes it, so a store never silently mixes two variants under one name.
"""

from __future__ import annotations

import hashlib
import json
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

from .vocab import (
    DEFAULT_LIFELONG_EXECUTION,
    DEFAULT_LOST_TARGET,
    DEFAULT_MAX_RETRIES,
    DEFAULT_MAX_STEPS,
    DEFAULT_MESSAGE_TOKENS,
    DEFAULT_REASSIGN,
    DEFAULT_ROUNDS,
    DEFAULT_STREAM_RATE,
    DEFAULT_SWITCH_PENALTY,
    DEFAULT_TIMEOUT,
    LIFELONG_EXECUTIONS,
    LIFELONG_POLICIES,
    POLICY_NAMES,
    STRATEGY_OPTIONS,
    Answers,
    Backend,
    Execution,
    Information,
    LostTarget,
    MapfSolver,
    Navigation,
    OnBadAnswer,
    Others,
    PolicyName,
    ProtocolMode,
    RankingMethod,
    RankingMode,
    Reassign,
    Structured,
    TemperatureWord,
    policy_defaults,
)

__all__ = ["LLM_FIELDS", "POLICY_NAMES", "PolicyName", "StrategySpec"]

#: The options of policy 'llm' only (:data:`goalassign.vocab.STRATEGY_OPTIONS` group ``llm``).
LLM_FIELDS: tuple[str, ...] = tuple(n for n, o in STRATEGY_OPTIONS.items() if o.group == "llm")


def _field(name: str) -> Any:
    """The pydantic ``Field`` of option ``name``, from :data:`goalassign.vocab.STRATEGY_OPTIONS`: its help
    (with its default) as the description, its bounds, strict types, finite floats and non-empty strings."""
    info = STRATEGY_OPTIONS[name]
    kw: dict[str, Any] = {"description": info.described()}
    if info.words:  # a number or a word: the number's bounds are in the field's type (:data:`Temperature`)
        return Field(info.default, **kw)
    if info.kind in ("int", "float", "bool"):
        kw["strict"] = True
    if info.kind in ("int", "float"):
        kw.update({k: v for k, v in (("ge", info.ge), ("gt", info.gt), ("le", info.le)) if v is not None})
    if info.kind == "float":
        kw["allow_inf_nan"] = False
    if info.kind in ("str", "path"):
        kw["min_length"] = 1
    return Field(**kw) if info.required else Field(info.default, **kw)


_T = STRATEGY_OPTIONS["temperature"]
#: A temperature: a finite number within the option's bounds, or ``server-default`` (none sent).
Temperature = Annotated[float, Field(strict=True, ge=_T.ge, le=_T.le, allow_inf_nan=False)] | TemperatureWord

#: Policies that rank from a partial view (``view_radius``).
VIEW_POLICIES = ("greedy", "llm")


class StrategySpec(BaseModel):
    """A strategy: a ranking policy with its protocol, execution and (for LLMs) model options."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str | None = _field("name")
    policy: PolicyName = _field("policy")
    ranking: RankingMode | None = _field("ranking")
    execution: Execution | None = _field("execution")
    protocol: ProtocolMode = _field("protocol")
    rounds: int | None = _field("rounds")
    message_tokens: int | None = _field("message_tokens")
    information: Information = _field("information")
    max_steps: int = _field("max_steps")
    lost_target: LostTarget | None = _field("lost_target")
    mapf_solver: MapfSolver = _field("mapf_solver")
    view_radius: int | None = _field("view_radius")
    goals_known: bool | None = _field("goals_known")
    navigation: Navigation | None = _field("navigation")
    stream_goals: int | None = _field("stream_goals")
    stream_rate: float | None = _field("stream_rate")
    horizon: int | None = _field("horizon")
    reassign: Reassign | None = _field("reassign")
    switch_penalty: int | None = _field("switch_penalty")
    # --- LLM options (policy 'llm' only) ---
    backend: Backend | None = _field("backend")
    base_url: str | None = _field("base_url")
    model: str | None = _field("model")
    api_key_env: str | None = _field("api_key_env")
    model_path: str | None = _field("model_path")
    n_ctx: int | None = _field("n_ctx")
    template: str | None = _field("template")
    reference_defects: bool | None = _field("reference_defects")
    on_bad_answer: OnBadAnswer | None = _field("on_bad_answer")
    answers: Answers | None = _field("answers")
    share_cache: bool | None = _field("share_cache")
    distances: bool | None = _field("distances")
    image: bool | None = _field("image")
    others: Others | None = _field("others")
    memory: bool | None = _field("memory")
    temperature: Temperature | None = _field("temperature")
    llm_seed: int | None = _field("llm_seed")
    structured: Structured | None = _field("structured")
    max_tokens: int | None = _field("max_tokens")
    timeout: float | None = _field("timeout")
    max_retries: int | None = _field("max_retries")
    concurrency: int | None = _field("concurrency")
    ranking_method: RankingMethod | None = _field("ranking_method")

    @model_validator(mode="after")
    def _llm_only(self) -> StrategySpec:
        if self.max_tokens is not None and 0 < self.max_tokens < 16:
            raise ValueError("max_tokens must be 0 (no cap) or at least 16")
        if self.policy != "llm":
            used = [f for f in LLM_FIELDS if getattr(self, f) is not None]
            if used:
                raise ValueError(f"option(s) {', '.join(used)} apply only to policy 'llm'")
        if self.ranking_method == "logprobs":
            used = [f for f in ("structured", "max_tokens") if getattr(self, f) is not None]
            if used:
                raise ValueError(f"option(s) {', '.join(used)} do not apply to ranking_method 'logprobs' "
                                 "(it reads one next-token distribution)")
        if self.protocol != "negotiate":
            used = [f for f in ("rounds", "message_tokens") if getattr(self, f) is not None]
            if used:
                raise ValueError(f"option(s) {', '.join(used)} apply only to protocol 'negotiate'")
        if self.goals_known is not None and self.view_radius is None:
            raise ValueError("goals_known applies only with view_radius")
        if self.view_radius is not None:
            if self.policy not in VIEW_POLICIES:
                raise ValueError(f"view_radius applies to policies {' and '.join(VIEW_POLICIES)} (the exact "
                                 "solvers and the decentralized protocols stay the full-information reference)")
            if self.image:
                raise ValueError("image does not apply with view_radius (the image shows the whole grid)")
        if self.navigation == "llm":
            if self.policy != "llm":
                raise ValueError("navigation 'llm' applies only to policy 'llm' (every other policy walks by "
                                 "navigation 'bfs', the default)")
            if self.resolved_execution() != "reference":
                raise ValueError("navigation 'llm' needs execution 'reference' (its blocking, collision and "
                                 "finishing rules)")
        if self.stream_rate is not None and self.stream_goals is None:
            raise ValueError("stream_rate applies only with stream_goals")
        if self.stream_goals is not None and self.resolved_execution() != "reference":
            raise ValueError("stream_goals (a dynamic world) runs under execution 'reference' only")
        if self.policy in ("optimal", "min-sum") and self.information != "full":
            raise ValueError(
                f"policy {self.policy!r} solves the whole team's problem and needs information 'full' "
                "(auction, cbaa and bottleneck are the restricted-information methods)"
            )
        self._task_pool_checks()
        return self

    def _task_pool_checks(self) -> None:
        """``horizon`` (a lifelong task pool) and its options: what runs one, and what does not apply there."""
        if self.horizon is None:
            used = [f for f in ("reassign", "switch_penalty") if getattr(self, f) is not None]
            if used:
                raise ValueError(f"option(s) {', '.join(used)} apply only with horizon (a task-pool episode)")
            return
        if self.policy not in LIFELONG_POLICIES:
            raise ValueError(f"policy {self.policy!r} does not schedule task pools (horizon); use one of "
                             f"{', '.join(LIFELONG_POLICIES)}")
        if self.execution is not None and self.execution not in LIFELONG_EXECUTIONS:
            raise ValueError(f"execution {self.execution!r} does not run task pools (horizon); use "
                             f"{' or '.join(LIFELONG_EXECUTIONS)}")
        if self.switch_penalty is not None and self.reassign != "until-pickup":
            raise ValueError("switch_penalty applies only with reassign 'until-pickup'")
        unused = ["ranking"] if self.ranking not in (None, "every-step") else []
        unused += [f for f in ("rounds", "message_tokens", "lost_target", "view_radius", "stream_goals")
                  if getattr(self, f) is not None]
        unused += [f for f, v in (("protocol", self.protocol != "one-round"), ("information", self.information != "full"),
                                  ("max_steps", self.max_steps != DEFAULT_MAX_STEPS)) if v]
        if unused:
            raise ValueError(f"option(s) {', '.join(unused)} do not apply with horizon (a task pool assigns free "
                             "agents at every step, with full information, for horizon steps)")

    @property
    def display_name(self) -> str:
        return self.name or self.policy

    def resolved_ranking(self) -> RankingMode:
        """The ranking, or the policy's default (:data:`goalassign.vocab.POLICY_DEFAULTS`)."""
        if self.horizon is not None:  # a task pool assigns free agents at every step
            return "every-step"
        return self.ranking or policy_defaults(self.policy).ranking

    def resolved_execution(self) -> Execution:
        """The execution, or the policy's default (:data:`goalassign.vocab.POLICY_DEFAULTS`); with a task
        stream (a dynamic world) the default is 'reference'; in a task pool (horizon) 'pibt'."""
        if self.execution is None and self.horizon is not None:
            return DEFAULT_LIFELONG_EXECUTION
        if self.execution is None and self.stream_goals is not None:
            return "reference"
        return self.execution or policy_defaults(self.policy).execution

    def options(self) -> dict[str, Any]:
        """Every option that affects results (name excluded, defaults resolved)."""
        data = self.model_dump(exclude={"name", "concurrency"}, exclude_none=True)
        if "base_url" in data:  # credentials in the URL are not part of the identity, nor stored
            from .redact import mask_url

            data["base_url"] = mask_url(data["base_url"])
        if self.view_radius is not None:
            data["goals_known"] = bool(self.goals_known)
        if self.protocol == "negotiate":
            data["rounds"], data["message_tokens"] = self.resolved_negotiation()
        if data.get("ranking_method") == "generate":
            del data["ranking_method"]  # the default: the same strategy as leaving it out
        if data.get("navigation") == "bfs":
            del data["navigation"]  # the default: the same strategy as leaving it out
        if data.get("answers") == "lenient":
            del data["answers"]  # the default: the same strategy as leaving it out
        if data.get("share_cache") is False:
            del data["share_cache"]  # the default
        if self.stream_goals is not None:
            data["stream_rate"] = self.resolved_stream_rate()
        if self.horizon is not None:
            data["reassign"] = self.resolved_reassign()
            if data["reassign"] == "until-pickup":
                data["switch_penalty"] = self.resolved_switch_penalty()
        data["ranking"] = self.resolved_ranking()
        data["execution"] = self.resolved_execution()
        if data["ranking"] == "once" and data["execution"] == "reference":
            data["lost_target"] = self.resolved_lost_target()
        else:
            data.pop("lost_target", None)  # no effect: not part of the identity
        return data

    def resolved_negotiation(self) -> tuple[int, int]:
        """(rounds, message_tokens) of protocol 'negotiate', defaults resolved
        (:data:`~goalassign.vocab.DEFAULT_ROUNDS`, :data:`~goalassign.vocab.DEFAULT_MESSAGE_TOKENS`: 1, 64)."""
        return self.rounds or DEFAULT_ROUNDS, self.message_tokens or DEFAULT_MESSAGE_TOKENS

    def resolved_stream_rate(self) -> float:
        """The task stream's arrival rate, default resolved (:data:`goalassign.vocab.DEFAULT_STREAM_RATE`)."""
        return self.stream_rate if self.stream_rate is not None else DEFAULT_STREAM_RATE

    def resolved_reassign(self) -> Reassign:
        """A task pool's reassignment rule, default resolved (:data:`~goalassign.vocab.DEFAULT_REASSIGN`: 'never')."""
        return self.reassign or DEFAULT_REASSIGN

    def resolved_switch_penalty(self) -> int:
        """The switching penalty of reassign 'until-pickup', default resolved
        (:data:`~goalassign.vocab.DEFAULT_SWITCH_PENALTY`: 1)."""
        return self.switch_penalty if self.switch_penalty is not None else DEFAULT_SWITCH_PENALTY

    def resolved_lost_target(self) -> LostTarget:
        """What an agent whose target was claimed does, default resolved
        (:data:`~goalassign.vocab.DEFAULT_LOST_TARGET`: 'stand')."""
        return self.lost_target or DEFAULT_LOST_TARGET

    def resolved_timeout(self) -> float:
        """Seconds per LLM request, default resolved (:data:`~goalassign.vocab.DEFAULT_TIMEOUT`: 120)."""
        return self.timeout if self.timeout is not None else DEFAULT_TIMEOUT

    def resolved_max_retries(self) -> int:
        """Retries of an LLM request, default resolved (:data:`~goalassign.vocab.DEFAULT_MAX_RETRIES`: 3)."""
        return self.max_retries if self.max_retries is not None else DEFAULT_MAX_RETRIES

    def fingerprint(self) -> str:
        """Hash of :meth:`options`, plus the prompt template's text for LLM strategies
        (an edited template file is another strategy)."""
        data = self.options()
        if self.policy == "llm":
            from .llm.backends import capabilities
            from .llm.decoding import resolve_decoding
            from .llm.prompt import load_template

            data["template_sha"] = load_template(self.template).sha
            local = capabilities(self.backend, self.base_url).local
            data["decoding"] = resolve_decoding(self, local=local).to_dict()
            if self.protocol == "negotiate":
                from .llm.messages import template

                data["negotiate_sha"] = [template(n).sha for n in ("negotiate-message.j2", "negotiate-exchange.j2")]
            if self.ranking_method == "logprobs":
                from .llm.logprobs import suffix_template

                data["logprobs_sha"] = suffix_template().sha
            if self.navigation == "llm":
                from .llm.moves import move_template, resolve_move_decoding

                data["move_sha"] = move_template().sha
                data["move_decoding"] = resolve_move_decoding(self, local=local).to_dict()
        blob = json.dumps(data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()[:16]
