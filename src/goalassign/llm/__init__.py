"""LLM agents: prompt templates, model backends, answer parsing, call cache and prices.

The policy itself is :class:`goalassign.policies.llm.LLMPolicy`; this package
holds its parts, each usable on its own:

``prompt``   build the variables of one agent's prompt and render a template
``parse``    turn a model's text into a complete :class:`~goalassign.state.Ranking`
``backends`` the ``openai`` (any OpenAI-compatible endpoint) and ``llama-cpp`` backends
``cache``    the content-addressed SQLite cache of model answers
``pricing``  the token price table behind ``cost_usd``
"""
