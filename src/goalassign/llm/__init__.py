"""LLM agents: prompt templates, model backends, answer parsing, call cache and prices.

The policy itself is :class:`goalassign.policies.llm.LLMPolicy`; this package
holds its parts, each usable on its own:

``session``  the model session: every model call (rank, logprobs, move, message) through one ``ask``
``prompt``   build the variables of one agent's prompt and render a template
``logprobs`` rankings read from next-token log-probabilities
``moves``    navigation ``llm``: the move prompt, its call and its answer
``messages`` protocol ``negotiate``: the message calls and the exchange in the ranking prompt
``parse``    turn a model's text into a complete :class:`~goalassign.state.Ranking`
``backends`` the ``openai`` (any OpenAI-compatible endpoint) and ``llama-cpp`` backends, and what
             each can do (``Capabilities``)
``calls``    one completion through the answer cache
``cache``    the content-addressed SQLite cache of model answers
``pricing``  the token price table behind ``cost_usd``
"""
