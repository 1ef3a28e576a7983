# Beyond the paper's limits (issue 10): partial observability, negotiation and rankings from
# log-probabilities, on the same 100 seeded paper worlds (N=20, k in 2..6, 15..30 obstacles) as
# experiments/paper.yaml. Run:   goalassign run experiments/beyond.yaml   (writes runs/beyond/report.html)
#
# Classical rows run on all 100 worlds. The LLM rows run the embedded SmolLM2-135M (llama-cpp, compact
# prompt, rank once) on a few worlds only: it takes seconds per call on 2 cores and ranks at chance
# (benchmarks/README.md), so these rows show the mechanisms and their costs (calls, tokens, messages),
# not what a capable model would do. Point them at a real model with backend/base_url/model.
# Compare rows only within a setting: full information vs a view radius, one-round vs negotiate.
# See docs/beyond.md.
title: "Beyond the paper: partial views, negotiation, log-probability rankings"
description: >-
  Greedy and the LLM agents under partial observability (each agent sees the cells within a Chebyshev
  view radius and plans on its own belief map), with R rounds of broadcast messages before each ranking
  (protocol negotiate; classical agents declare their first choice), and SmolLM2 ranking by the next-token
  probabilities of the goal letters. Optimal and Random are the full-information references.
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
