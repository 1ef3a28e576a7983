"""The episode state sits below the policies: prompts, parsing, negotiation and belief maps read it
from goalassign.state, and goalassign.policies.base still offers the same classes."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from goalassign import state
from goalassign.distance import Distances
from goalassign.policies import base
from goalassign.world import Scenario

#: Modules that read the episode state and must not load a policy module when imported.
BELOW_POLICIES = ("goalassign.state", "goalassign.llm.parse", "goalassign.llm.prompt", "goalassign.llm.logprobs",
                  "goalassign.execution.negotiation", "goalassign.execution.beliefs", "goalassign.execution.navigation",
                  "goalassign.execution.kernel")


@pytest.mark.parametrize("module", BELOW_POLICIES)
def test_module_imports_no_policy_module(module: str) -> None:
    code = f"import sys, json, {module}; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    mods = set(json.loads(out.stdout.strip().splitlines()[-1]))
    assert module in mods
    assert not {m for m in mods if m.startswith("goalassign.policies")}, module


def test_policies_base_re_exports_the_state_classes() -> None:
    for name in state.__all__:
        assert getattr(base, name) is getattr(state, name), name
    assert set(state.__all__) <= set(base.__all__)


def test_agent_view_reads_the_shared_state() -> None:
    sc = Scenario.from_dict({"size": 4, "agents": [[0, 0], [3, 3]], "goals": [[0, 3], [3, 0]], "obstacles": []})
    d = Distances(sc)
    st = state.EpisodeState(sc, d, 0, np.array(sc.agents, dtype=np.int64), np.ones(2, dtype=bool), [0, 1],
                            np.full(2, -1))
    view = state.AgentView(1, st)
    assert view.position == (3, 3)
    assert view.own_distances().tolist() == [3, 3]
    assert view.by_distance() == [0, 1]  # equal distances: letter order
    assert view.row_in_team() == 1 and st.matrix().tolist() == [[3, 3], [3, 3]]
    with pytest.raises(PermissionError):
        state.AgentView(0, st, "restricted").team_matrix()
