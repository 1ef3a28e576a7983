# The paper's Table I on 100 seeded 'paper' worlds (N=20, k in 2..6, 15..30 obstacles),
# plus rows of our own. Run:   goalassign run experiments/paper.yaml   (writes runs/paper/report.html)
#
# LLM rows: GPT-4.1 through the openai backend when OPENAI_API_KEY is set, with the paper's prompt
# (template 'paper': the reference prompt's facts and asks), its decoding (temperature 1e-7, no seed,
# free text with the JSON in a fenced block, no token cap) and its answer reading (answers: reference:
# the first fenced JSON or from the first '{', letters on the board only, a partial ranking kept
# partial, one random goal when nothing is left; see docs/semantics.md). Every row and trial asks the
# model afresh (the answer cache is scoped by row and trial), and the file runs 2 trials per world as
# the reference evaluation did; the report gives per-trial and pooled means. Without a key they
# fall back to the embedded SmolLM2-135M (llama-cpp, compact prompt, no image); it takes seconds
# per call on 2 cores (an every-step episode makes k x makespan calls, up to ~90 with 6 agents), so
# the fallback rows run on the two smallest worlds only (`fallback.subset`: w00011 and w00083, 2 agents
# each and the shortest distances), with a 64-token answer cap: they check the pipeline, not a model.
# Use `fallback.worlds: N` for the first N worlds instead.
# The LLaVA row needs an OpenAI-compatible endpoint serving LLaVA (e.g. Ollama:
# LLAVA_BASE_URL=http://127.0.0.1:11434/v1); without one it is skipped with a note. It sends no
# temperature (the server's default sampling, as the reference's Ollama call did) and reads answers as
# the reference's LLaVA agent did (answers: reference-ollama).
# `goalassign run experiments/paper.yaml --full` runs every row on all 100 worlds.
title: "Decentralized goal assignment: the paper's Table I, reproduced"
description: >-
  Mean makespan over 100 seeded random 20x20 worlds (2-6 agents, 15-30 obstacles), each strategy on the
  same worlds. Optimal and Random are scored statically (the max BFS distance of their assignment), the
  other rows by the paper's step simulation, as in the paper.
worlds: {preset: paper, count: 100, seed: 0}
trials: 2                  # the reference evaluation's TRIALS_PER_CASE
out: runs/paper
llm_concurrency: 2
fallback:
  action: swap
  # share_cache + one llm_seed: the stand-in's second trial and its rows' identical t=0 prompts reuse the
  # first answers (a pipeline check needs no independent calls, and it keeps the job within minutes)
  set: {backend: llama-cpp, base_url: null, model: null, api_key_env: null, image: false, template: compact,
        max_tokens: 64, share_cache: true, llm_seed: 0}
  subset: [w00011, w00083]   # 2 agents each: about 45 model calls for the three rows
strategies:
  # --- the paper's rows
  - {name: Optimal, policy: optimal}
  - name: GPT-4.1 every step, distances
    policy: llm
    backend: openai
    model: gpt-4.1
    ranking: every-step
    distances: true
    image: true
    answers: reference
  - name: GPT-4.1 once, distances
    policy: llm
    backend: openai
    model: gpt-4.1
    ranking: once
    distances: true
    image: true
    answers: reference
  - name: GPT-4.1 every step, no distances
    policy: llm
    backend: openai
    model: gpt-4.1
    ranking: every-step
    distances: false
    image: true
    answers: reference
  - {name: Greedy, policy: greedy, ranking: every-step}
  - {name: Random, policy: random}
  - name: LLaVA every step
    policy: llm
    backend: openai
    model: llava
    base_url_env: LLAVA_BASE_URL
    ranking: every-step
    distances: true
    image: true
    temperature: server-default  # no temperature sent: the server's default, as the reference's Ollama call
    answers: reference-ollama    # the reference LLaVA agent's reading (one seeded random goal when nothing is left)
    fallback: {action: skip}
  # --- ours
  - name: GPT-4.1 every step, distances, informed prompt
    policy: llm
    backend: openai
    model: gpt-4.1
    template: informed         # + the priority rule, the mechanics and a tie-break; structured output
    answers: lenient           # ours: repairs labels and quotes, completes a partial ranking by distance
    ranking: every-step
    distances: true
    image: true
    fallback: {action: skip}   # a stand-in would run the same compact prompt as the rows above
    notes: "ours: the paper's prompt plus what its model was never told (docs/semantics.md)"
  - {name: Min-sum (Hungarian), policy: min-sum}
  - {name: "Optimal, simulated", policy: optimal, execution: reference,
     notes: "the optimal assignment walked by the paper's step simulation: collisions can delay it, and an
       agent whose goal another agent steps on first stands still (rank once, as in the reference), which
       fails the run"}
  - {name: Auction, policy: auction}
  - {name: CBAA, policy: cbaa}
  - {name: Bottleneck (distributed), policy: bottleneck}
