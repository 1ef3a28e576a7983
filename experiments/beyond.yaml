# Beyond the paper's limits (issue 10): partial observability, negotiation and rankings from
# log-probabilities, on the same 100 seeded paper worlds (N=20, k in 2..6, 15..30 obstacles) as
# experiments/paper.yaml. Run:   goalassign run experiments/beyond.yaml   (writes runs/beyond/report.html)
#
# Classical rows run on all 100 worlds. The LLM rows run the embedded SmolLM2-135M (llama-cpp, compact
# prompt, rank once) on a few worlds only: it takes seconds per call on 2 cores and ranks at chance
# (benchmarks/README.md), so these rows show the mechanisms and their costs (calls, tokens, messages),
# not what a capable model would do. Point them at a real model with backend/base_url/model.
# Without an API key the whole file took 8 min 46 s (14 min 23 s while other jobs shared it) on the 2-core
# development machine (2026-12-13), about 7 of them for the navigation stand-in's 84 calls
# (docs/beyond.md has the numbers).
# The report groups the rows by setting (full information or a view radius, one round or negotiate with
# R rounds, a static world or a task stream, BFS or LLM navigation): compare rows only within a section.
# See docs/beyond.md.
title: "Beyond the paper: partial views, negotiation, task streams, LLM navigation, log-probability rankings"
description: >-
  Greedy and the LLM agents under partial observability (each agent sees the cells within a Chebyshev
  view radius and plans on its own belief map), with R rounds of broadcast messages before each ranking
  (protocol negotiate; classical agents declare their first choice), in a lifelong task stream (20 more
  goals arriving as a Poisson stream; a served agent is free again), with the model choosing every move
  (navigation llm), and SmolLM2 ranking by the next-token probabilities of the goal letters. Each setting
  is its own table, with its own Optimal / Greedy references where they ran in it.
worlds: {preset: paper, count: 100, seed: 0}
trials: 1
out: runs/beyond
llm_concurrency: 1
strategies:
  # --- full-information references
  - {name: Optimal, policy: optimal}
  - {name: Greedy, policy: greedy, ranking: every-step}
  - {name: Random, policy: random}
  # --- partial observability (greedy every step; radius >= 19 is full information exactly)
  - {name: "Greedy, view radius 8", policy: greedy, view_radius: 8}
  - {name: "Greedy, view radius 5", policy: greedy, view_radius: 5}
  - {name: "Greedy, view radius 3", policy: greedy, view_radius: 3}
  - {name: "Greedy, view radius 2", policy: greedy, view_radius: 2}
  - {name: "Greedy, view radius 3, goals known", policy: greedy, view_radius: 3, goals_known: true}
  # --- negotiation: declare-then-rank, the classical counterpart (same assignment, message budget counted)
  - {name: "Greedy, negotiate 1 round", policy: greedy, protocol: negotiate, rounds: 1}
  - {name: "Greedy, negotiate 3 rounds", policy: greedy, protocol: negotiate, rounds: 3}
  # --- lifelong task stream: 20 more goals per world, a Poisson stream of 0.5 goals per step (seeded per
  #     world, the same stream for every row); service time from a goal's appearance to its arrival
  - {name: "Greedy, stream of 20", policy: greedy, stream_goals: 20, stream_rate: 0.5}
  - {name: "Optimal every step, stream of 20", policy: optimal, ranking: every-step, stream_goals: 20,
     stream_rate: 0.5}
  - {name: "Random, stream of 20", policy: random, stream_goals: 20, stream_rate: 0.5}
  # --- stand-in model rows (a few worlds)
  - name: "SmolLM2 logprobs, once"
    policy: llm
    backend: llama-cpp
    template: compact
    ranking: once
    ranking_method: logprobs
    worlds: 6
  - name: "SmolLM2 logprobs, once, view radius 5, goals known"
    policy: llm
    backend: llama-cpp
    template: compact
    ranking: once
    ranking_method: logprobs
    view_radius: 5
    goals_known: true      # rank once: an agent that saw no goal at t=0 would never get one
    worlds: 6
  - name: "SmolLM2 negotiate 1 round, logprobs, once"
    policy: llm
    backend: llama-cpp
    template: compact
    ranking: once
    ranking_method: logprobs
    protocol: negotiate
    rounds: 1
    message_tokens: 24
    worlds: 3
  # --- LLM navigation: the model picks every move (one call per agent and step). Without OPENAI_API_KEY
  #     the embedded SmolLM2 stands in on the two 2-agent worlds with a 20-step limit (about 3 s per move
  #     call here; it moves at chance, so most of its episodes would otherwise run all 100 steps)
  - name: "GPT-4.1 once, distances, navigation llm"
    policy: llm
    backend: openai
    model: gpt-4.1
    ranking: once
    distances: true
    navigation: llm
    fallback:
      action: swap
      set: {backend: llama-cpp, base_url: null, model: null, api_key_env: null, image: false, template: compact,
            max_tokens: 64, max_steps: 20}
      subset: [w00011, w00083]   # 2 agents each (optimal makespans 4 and 6)
    notes: "the stand-in runs with a 20-step limit (max_steps: 20)"
