"""Experiments beyond the paper (`qoselm-mj reproduce heldout|hand|ablate`): agents
trained on random arenas and evaluated on unseen and hand-made ones; the hand-made arenas
learned from scratch under the paper's reward and the trap option; the path-error
ablation on paper_pso14 with pure pursuit and DQN as controls."""

from __future__ import annotations

from ..config import resolve
from ..training.rundir import RunDir
from .runs import dqn_spec, make_spec, pso_sets, run_many, slug
from .stats import group_stats, quartiles

# The path-error ablation on paper_pso14 (`reproduce ablate`): learners x reward readings,
# with DQN as the control (does an option fix DQN? then the learner is the rest).
ABLATION = (
    ("Q-OSELM, paper reward (default: influence 1 m)", "q-oselm", []),
    ("Q-OSELM, influence 0.3 m", "q-oselm", ["env.influence=0.3"]),
    ("Q-OSELM, progress R_goal, influence 0.3 m", "q-oselm",
     ['env.goal_reward="progress"', "env.influence=0.3"]),
    ("Q-OSELM, geodesic R_goal, influence 0.3 m", "q-oselm",
     ['env.goal_reward="geodesic"', "env.influence=0.3"]),
    ("Q-OSELM, 128 hidden nodes, influence 0.3 m", "q-oselm",
     ["agent.n_hidden=128", "env.influence=0.3"]),
    ("Q-OSELM, lambda-returns 0.8, influence 0.3 m", "q-oselm",
     ["agent.trace_lambda=0.8", "env.influence=0.3"]),
    ("PSO-ELM, paper reward", "pso-elm", ["agent.n_particles=80"]),
    ("PSO-ELM, influence 0.3 m", "pso-elm", ["agent.n_particles=80", "env.influence=0.3"]),
    ("DQN, paper reward", "dqn", []),
    ("DQN, influence 0.3 m", "dqn", ["env.influence=0.3"]),
    ("DQN on Q-OSELM's inputs, paper reward", "dqn", ["agent.features=sectors"]),
    ("DQN on Q-OSELM's inputs, influence 0.3 m", "dqn",
     ["agent.features=sectors", "env.influence=0.3"]),
    ("DQN on Q-OSELM's inputs, progress R_goal, influence 0.3 m", "dqn",
     ["agent.features=sectors", 'env.goal_reward="progress"', "env.influence=0.3"]),
)
ABLATION_SEEDS = tuple(range(100, 112))  # tuning seeds: settings are chosen here

# The hand-made held-out arenas (models/scenarios/hand_*.xml): kinds nobody tuned to.
HAND_ARENAS = ("hand_u_trap", "hand_long_wall", "hand_zigzag", "hand_door", "hand_clutter",
               "hand_pocket", "hand_hall", "hand_facing_away")
HAND_TIME_LIMIT = 120.0  # seconds: the zig-zag and the hall are 20+ m of driving
# Reward options reported beside the paper's on the hand-made arenas (README: traps).
TRAP_REWARDS = {"paper": [], "geodesic": ['env.goal_reward="geodesic"']}


def exp_heldout(out, st, jobs, progress):
    """Beyond the paper: train on a new random arena every episode, evaluate on unseen ones."""
    from ..fileio import write_text
    from ..training.evaluate import SavedAgent
    from ..training.rollout import episode_metrics
    from ..world.generator import generate
    from ..world.scenario import load_scenario

    nobs = st["heldout_obstacles"]
    specs = []
    for algo, E in st["heldout_episodes"].items():
        extra = pso_sets(70, st["pso_small"]) if algo == "pso-elm" else []
        for seed in range(st["heldout_seeds"]):
            specs.append(make_spec(out, f"heldout_{algo}_s{seed}", algo, "paper_fig7", E, seed,
                                   extra + [f"train.random_obstacles={nobs}",
                                            f"train.arena_seed={100_000 * (seed + 1)}"]))
    res = run_many(specs, jobs, progress, "heldout: training")
    arena_dir = out / "heldout_arenas"
    arena_dir.mkdir(parents=True, exist_ok=True)
    scenarios = []
    for i in range(st["heldout_eval"]):
        p = arena_dir / f"eval_{i:03d}.xml"
        if not p.is_file():
            write_text(p, generate(nobs, 900_000 + i, name=f"eval_{i:03d}"))
        scenarios.append(load_scenario(p))
    hand = [load_scenario(name) for name in st["hand_arenas"]]
    table = {}
    for spec in specs:
        r = res[spec["name"]]
        saved = SavedAgent(r["path"])

        def greedy(arenas, **settings):
            outcomes = []
            for sc in arenas:
                m = episode_metrics(saved.rollout(saved.env(sc, **settings)),
                                    sc.shortest.length)
                outcomes.append({"scenario": sc.name, "success": m["success"],
                                 "collision": m["collision"], "path_error": m["path_error"]})
            return outcomes

        outcomes = greedy(scenarios)
        on_hand = greedy(hand, time_limit=HAND_TIME_LIMIT)
        table.setdefault(spec["algo"], []).append({
            "seed": spec["seed"], "train_episodes": spec["episodes"],
            "success_rate": sum(o["success"] for o in outcomes) / len(outcomes),
            "collision_rate": sum(o["collision"] for o in outcomes) / len(outcomes),
            "path_error": quartiles([o["path_error"] for o in outcomes if o["success"]]),
            "outcomes": outcomes,
            "hand_success_rate": sum(o["success"] for o in on_hand) / max(len(on_hand), 1),
            "hand_outcomes": on_hand})
    return {"obstacles": nobs, "eval_arenas": len(scenarios),
            "eval_seeds": f"900000..{900_000 + len(scenarios) - 1}",
            "train_seeds": "100000*(seed+1) + episode", "hand_arenas": list(st["hand_arenas"]),
            "hand_time_limit": HAND_TIME_LIMIT, "algos": table}


def exp_hand(out, st, jobs, progress):
    """Beyond the paper: Q-OSELM and PSO-ELM learn each hand-made arena from scratch, under
    the paper's reward and under the trap option (TRAP_REWARDS), hand_episodes at most."""
    cells = []
    for arena in st["hand_arenas"]:
        for rname, rsets in TRAP_REWARDS.items():
            for algo in ("q-oselm", "pso-elm"):
                extra = pso_sets(70, st["pso_small"]) if algo == "pso-elm" else []
                for seed in range(st["hand_seeds"]):
                    spec = make_spec(out, f"hand_{arena}_{rname}_{algo}_s{seed}", algo, arena,
                                     st["hand_episodes"], seed,
                                     extra + rsets + [f"env.time_limit={HAND_TIME_LIMIT}",
                                                      "train.stop_on_convergence=true"])
                    cells.append((spec, arena, rname, algo))
    res = run_many([c[0] for c in cells], jobs, progress, "hand-made arenas")
    table = {}
    for spec, arena, rname, algo in cells:
        table.setdefault(rname, {}).setdefault(algo, {}).setdefault(arena, []).append(
            res[spec["name"]])
    out_t = {}
    for rname, algos in table.items():
        for algo, arenas in algos.items():
            per = {a: group_stats(rs) for a, rs in arenas.items()}
            runs = [r for rs in arenas.values() for r in rs]
            out_t.setdefault(rname, {})[algo] = {
                "per_arena": {a: {k: g[k] for k in ("runs", "converged", "optimal",
                                                     "near_optimal", "never_succeeded",
                                                     "converged_at", "path_error",
                                                     "first_greedy_success")}
                              for a, g in per.items()},
                "converged_share": sum(g["converged"] for g in per.values()) / len(runs),
                "succeeded_share": sum(g["runs"] - g["never_succeeded"]
                                       for g in per.values()) / len(runs)}
    return {"arenas": list(st["hand_arenas"]), "seeds": st["hand_seeds"],
            "episodes": st["hand_episodes"], "time_limit": HAND_TIME_LIMIT,
            "rewards": {k: v for k, v in TRAP_REWARDS.items()}, "table": out_t}


def exp_ablate(out, st, jobs, progress):
    """The path-error floor on paper_pso14 (issue of the README's Interpretation section):
    each ABLATION cell on the tuning seeds, with two controls per reward reading: pure
    pursuit of the shortest path with the same actions (its path error and discounted
    return) and, for every converged ELM run, whether its longer greedy path earns more
    than pursuit's under that reward (then the reward, not the learner, keeps it long)."""
    from ..learn.controllers import discounted_return, pursuit_episode
    from ..training.build import make_env
    from ..world.actions import ActionSet

    seeds = st["ablate_seeds"]
    specs, cells = [], []
    for label, algo, sets in ABLATION:
        cell = []
        for seed in seeds:
            name = f"ablate_{algo}__{slug('_'.join(sets)) if sets else 'default'}__s{seed}"
            full = list(sets) + ["train.stop_on_convergence=true"]
            spec = make_spec(out, name, algo, "paper_pso14", st["ablate_episodes"], seed, full)
            if algo == "dqn":
                spec.update(dqn_spec("paper_pso14", seed, full, st["ablate_dqn_budget"],
                                     out / "dqn" / name))
            specs.append(spec)
            cell.append(spec)
        cells.append((label, algo, sets, cell))
    res = run_many(specs, jobs, progress, "ablate")
    rows = []
    for label, algo, sets, cell in cells:
        runs = [res[s["name"]] for s in cell]
        g = group_stats(runs)
        env_sets = [x for x in sets if x.startswith("env.")]
        cfg = resolve("q-oselm", None, env_sets, scenario="paper_pso14")
        pp = pursuit_episode(make_env(cfg), ActionSet(cfg["agent"]["actions"]),
                             gamma=cfg["agent"]["gamma"])
        prefers = []
        if algo != "dqn":
            for r in runs:
                k = r["summary"]["converged_at"]
                if k is not None:
                    ep = RunDir(r["path"]).load_episode(k)
                    prefers.append(discounted_return(ep["greedy_reward"], cfg["agent"]["gamma"])
                                   >= pp["discounted_return"])
        rows.append({"label": label, "algo": algo, "sets": list(sets),
                     **{k: g[k] for k in ("runs", "converged", "failures", "optimal",
                                          "near_optimal", "sub_optimal", "converged_at",
                                          "path_error", "first_greedy_success", "per_run")},
                     "pursuit": {"path_error": pp["path_error"], "outcome": pp["outcome"],
                                 "discounted_return": pp["discounted_return"]},
                     "reward_prefers_learned": (sum(prefers) / len(prefers)) if prefers else None})
    return {"scenario": "paper_pso14", "seeds": list(seeds), "episodes": st["ablate_episodes"],
            "dqn_budget": st["ablate_dqn_budget"], "cells": rows}


# `reproduce learners` (opt-in, not in `all`): the learners beyond the paper beside the
# paper's Q-OSELM on the same protocols and seeds.
NEW_LEARNERS = ("q-oselm-ensemble",)
# Their named settings (README, "The hand-made arenas, fourth round"): the ensemble's
# greedy policy follows the Polyak average of its members' weights (chosen on tuning seeds).
NEW_LEARNER_SETTINGS = {"q-oselm-ensemble": ["agent.greedy_average=0.8"]}
# pso14's reward readings: the paper's, and the obstacle term's reach cut to 0.3 m (the
# precision goal's reading, README "What keeps greedy paths long").
PSO14_REWARDS = {"paper": [], "influence 0.3": ["env.influence=0.3"]}
LEARNERS_HAND_FACTOR = 4  # the hand arenas: 4 x hand's seeds (12 in the full budget;
# --quick: hand's own seeds)


def learners_hand_seeds(st: dict) -> int:
    """Seeds per hand-made arena of `reproduce learners`: LEARNERS_HAND_FACTOR x hand's
    (hand's own under --quick, whose budget marks itself with pso_small)."""
    return st["hand_seeds"] * (1 if st["pso_small"] else LEARNERS_HAND_FACTOR)


def exp_learners(out, st, jobs, progress):
    """Beyond the paper: NEW_LEARNERS and Q-OSELM on Table 1's scenario (paper_fig7,
    qoselm_episodes), on pso14 (pso14_runs seeds, pso_episodes, both PSO14_REWARDS) and on
    the hand-made arenas from scratch (learners_hand_seeds seeds, both TRAP_REWARDS); stop
    at convergence everywhere; each new learner with its NEW_LEARNER_SETTINGS."""
    algos = ("q-oselm",) + NEW_LEARNERS
    cells = []  # (spec, part, reading, algo, arena)
    for algo in algos:
        stop = NEW_LEARNER_SETTINGS.get(algo, []) + ["train.stop_on_convergence=true"]
        for seed in range(st["table1_runs"]):
            cells.append((make_spec(out, f"learners_fig7_{algo}_s{seed}", algo, "paper_fig7",
                                    st["qoselm_episodes"], seed, stop),
                          "table1", "paper", algo, "paper_fig7"))
        for rname, rsets in PSO14_REWARDS.items():
            for seed in range(st["pso14_runs"]):
                cells.append((make_spec(out, f"learners_pso14_{slug(rname)}_{algo}_s{seed}", algo,
                                        "paper_pso14", st["pso_episodes"], seed, rsets + stop),
                              "pso14", rname, algo, "paper_pso14"))
        for arena in st["hand_arenas"]:
            for rname, rsets in TRAP_REWARDS.items():
                for seed in range(learners_hand_seeds(st)):
                    sets = rsets + [f"env.time_limit={HAND_TIME_LIMIT}"] + stop
                    cells.append((make_spec(out, f"learners_hand_{arena}_{rname}_{algo}_s{seed}",
                                            algo, arena, st["hand_episodes"], seed, sets),
                                  "hand", rname, algo, arena))
    res = run_many([c[0] for c in cells], jobs, progress, "learners")
    groups = {}
    for spec, part, rname, algo, arena in cells:
        groups.setdefault((part, rname, algo, arena), []).append(res[spec["name"]])
    keep = ("runs", "converged", "failures", "optimal", "near_optimal", "sub_optimal",
            "converged_at", "path_error", "first_greedy_success", "never_succeeded")
    out_t = {"table1": {}, "pso14": {}, "hand": {}}
    for (part, rname, algo, arena), rs in groups.items():
        g = {k: v for k, v in group_stats(rs).items() if k in keep}
        if part == "hand":
            h = out_t["hand"].setdefault(rname, {}).setdefault(algo, {"per_arena": {}})
            h["per_arena"][arena] = g
        else:
            out_t[part].setdefault(rname, {})[algo] = g
    for algos_t in out_t["hand"].values():
        for t in algos_t.values():
            per = t["per_arena"].values()
            n = sum(g["runs"] for g in per)
            t["converged_share"] = sum(g["converged"] for g in per) / n
            t["succeeded_share"] = sum(g["runs"] - g["never_succeeded"] for g in per) / n
    return {"algos": list(algos), "new_learners": list(NEW_LEARNERS),
            "settings": {a: list(v) for a, v in NEW_LEARNER_SETTINGS.items()},
            "table1": {"scenario": "paper_fig7", "runs": st["table1_runs"],
                       "episodes": st["qoselm_episodes"], "table": out_t["table1"]},
            "pso14": {"runs": st["pso14_runs"], "episodes": st["pso_episodes"],
                      "rewards": dict(PSO14_REWARDS), "table": out_t["pso14"]},
            "hand": {"arenas": list(st["hand_arenas"]),
                     "seeds": learners_hand_seeds(st),
                     "episodes": st["hand_episodes"], "time_limit": HAND_TIME_LIMIT,
                     "rewards": dict(TRAP_REWARDS), "table": out_t["hand"]}}
