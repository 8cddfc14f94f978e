"""Why does a converged Q-OSELM run fail a later greedy evaluation? (issue 17, item 1)

    python tools/keep_diagnose.py --seeds 100-119 [--scenario paper_fig7] [--episodes 15]
                                  [--algo q-oselm] [--set KEY=VALUE]...

Trains each seed as `qoselm-mj train` does (the same learner, the same episode loop: its
metrics are the run's) and, at every greedy evaluation after the run converged (5 greedy
successes in a row), also evaluates the greedy policy of other networks, each built from the
state the agent had just before this episode (the one whose evaluation succeeded):

* prev:      that network itself, evaluated again (the control: evaluation is deterministic);
* seq:       after this episode's sequential OS-ELM steps (eq. 16, 20), before the refit;
* refit_old: the previous network refitted again on the OLD transitions only (no new data,
             no sequential steps): the end-of-episode refit's own rounds (eq. 1 targets
             recomputed, eq. 7) drifting;
* refit_all: the previous network refitted on all transitions, this episode's included, but
             without the sequential steps: the new transitions' effect through the refit;
* actual:    the network the run evaluates (sequential steps, then the refit).

The agent's state is restored after each extra evaluation, so the run goes on unchanged.
Prints per variant: evaluations, successes; and on the actual failures, how many of each
variant succeed.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

VARIANTS = ("prev", "seq", "refit_old", "refit_all", "actual")


def diagnose(cfg: dict) -> list[dict]:
    from qoselm_mj.learn.learners import from_config, play_episode
    from qoselm_mj.training.build import build_agent, make_env

    env = make_env(cfg)
    agent = build_agent(cfg)
    learner = from_config(cfg, env, agent)
    captured = {}
    orig_refit = agent.refit_from_storage

    def refit_hook():
        captured["B_seq"] = np.array(agent.B)
        orig_refit()

    agent.refit_from_storage = refit_hook

    def greedy_ok(B) -> bool:
        keep = agent.get_state()
        agent.B[...] = B
        agent._cache = {}
        ep = play_episode(learner._adapter, agent, learn=False, greedy=True)
        agent.set_state(keep)
        return ep.outcome == "success"

    def refit_from(state, n_keep):
        keep = agent.get_state()
        agent.set_state(state)
        mem = agent.memory
        if n_keep is not None:
            mem.n, mem.head = n_keep, n_keep % mem.capacity
        orig_refit()
        B = np.array(agent.B)
        agent.set_state(keep)
        return B

    streak, events = 0, []
    for k in range(cfg["episodes"]):
        before = agent.get_state()
        n_before = agent.memory.n
        conv = streak >= 5
        info = learner.run_episode()
        ok = info.greedy.outcome == "success"
        if conv and agent.memory.n < agent.memory.capacity:
            ev = {"episode": k + 1, "actual": ok,
                  "prev": greedy_ok(_B_of(before)),
                  "seq": greedy_ok(captured["B_seq"]),
                  "refit_old": greedy_ok(refit_from(before, n_before)),
                  "refit_all": greedy_ok(refit_from(_with_memory(before, agent), None))}
            events.append(ev)
        streak = streak + 1 if ok else 0
    return events


def _B_of(state):
    """The output weights B inside an agent state tree."""
    stack = [state]
    while stack:
        s = stack.pop()
        if isinstance(s, dict):
            if "B" in s and "beta_target" in s:
                return np.array(s["B"])
            stack.extend(s.values())
    raise KeyError("B")


def _with_memory(state, agent):
    """`state` (the agent before the episode) with the agent's current store (this episode's
    transitions included)."""
    import copy

    s = copy.deepcopy(state)
    stack = [s]
    while stack:
        d = stack.pop()
        if isinstance(d, dict):
            if "memory" in d and "beta_target" in d:
                d["memory"] = agent.memory.get_state()
                return s
            stack.extend(d.values())
    raise KeyError("memory")


def main(argv=None) -> int:
    from qoselm_mj.config import resolve
    from qoselm_mj.experiments.sweep import parse_seeds

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algo", default="q-oselm")
    ap.add_argument("--scenario", default="paper_fig7")
    ap.add_argument("--episodes", type=int, default=15)
    ap.add_argument("--seeds", default="100-119")
    ap.add_argument("--set", action="append", default=[], dest="sets")
    ap.add_argument("--json", default="")
    a = ap.parse_args(argv)
    allev = []
    for seed in parse_seeds(a.seeds):
        cfg = resolve(a.algo, None, a.sets, scenario=a.scenario, episodes=a.episodes, seed=seed)
        ev = diagnose(cfg)
        for e in ev:
            e["seed"] = seed
        allev += ev
        print(f"seed {seed}: {len(ev)} later evaluations, actual failures "
              f"{sum(not e['actual'] for e in ev)}", flush=True)
    fails = [e for e in allev if not e["actual"]]
    print(f"{len(allev)} later evaluations, {len(fails)} actual failures")
    print("| variant | succeed / all later evaluations | succeed / at the actual failures |")
    print("| --- | --- | --- |")
    for v in VARIANTS:
        print(f"| {v} | {sum(e[v] for e in allev)} / {len(allev)} | "
              f"{sum(e[v] for e in fails)} / {len(fails)} |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(allev, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
