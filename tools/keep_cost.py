"""The cost of agent.greedy_average (issue 17): the same 10 logged Q-OSELM training episodes of
paper_pso14 seed 0 replayed (bench._replay: act, learn, end of episode with the refit) for a
fresh Q-OSELM, a Q-OSELM with greedy_average 0.8 and a Q-OSELM-Ensemble with it; 3 repeats
interleaved, medians, one BLAS thread.   python tools/keep_cost.py"""
import statistics, subprocess
from qoselm_mj.config import resolve
from qoselm_mj.training.build import build_agent
from qoselm_mj.experiments.bench import _logged_qoselm_episodes, _replay, one_blas_thread
with one_blas_thread():
    env, qcfg, logged = _logged_qoselm_episodes("paper_pso14", 0, 10)
    cfgs = {"q-oselm": qcfg,
            "q-oselm tau0.8": resolve("q-oselm", None, ["agent.greedy_average=0.8"], scenario="paper_pso14", seed=0),
            "ensemble tau0.8": resolve("q-oselm-ensemble", None, ["agent.greedy_average=0.8"], scenario="paper_pso14", seed=0)}
    t = {k: [] for k in cfgs}
    for _ in range(3):
        for k, c in cfgs.items():
            t[k].append(_replay(env, build_agent(c), logged))
m = {k: statistics.median(v) for k, v in t.items()}
print("steps", sum(len(e) for e in logged), {k: round(v / 10, 3) for k, v in m.items()})
print({k: round(v / m["q-oselm"], 2) for k, v in m.items()})
print(subprocess.run(["uptime"], capture_output=True, text=True).stdout)
