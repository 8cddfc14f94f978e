"""A deep-RL baseline: Stable-Baselines3 DQN on the same task, actions and protocol.

    pip install torch==2.13.0 && pip install -e '.[bench]'
    python -m qoselm_mj.experiments.dqn --scenario paper_fig7 --seed 0 --budget 100000 --json

Same task: the Gymnasium face `qoselm_mj.gym.QoselmEnv` of the dm_control task (same
physics, reward, observation content, episode protocol), with the discrete action set of
the ELM agents (default "arc3").  The network sees the flat observation (every beam's
range / cutoff, then goal distance in m, sin and cos of the bearing) unscaled: no
normalisation is added, so nothing the other learners lack is given to this one.

Same protocol as `qoselm_mj.training.train`: after each finished training episode one greedy
episode (deterministic=True: argmax Q, no exploration, no learning) runs from the start
on a separate environment instance; convergence is the first training episode k whose
greedy episode succeeds and so do the next 4 (`train.summarize`'s definition).  Training
stops as soon as that holds, or when the step budget (training env steps) is spent.
Time-limit cuts are truncations (SB3's replay buffer bootstraps there, handle_timeout_
termination), collisions and successes are terminal, as in the dm_env discount.

DQN configuration (DEFAULT_DQN; override any key through dqn_kwargs), chosen for a
19-input, 3-action problem with 100-600-step episodes on a 2-core CPU:

* MlpPolicy with two hidden layers of 64 ReLU units (ample for 19 inputs; bigger nets cost
  wall time without a visible gain on tasks of this size).
* gamma 0.95, the discount all other agents use (learn.options, paper sec. 4.1).
* Adam, learning rate 1e-3; batch 64; one gradient step every 4 env steps (train_freq 4,
  the DQN-paper ratio, keeps the gradient cost per env step low on a CPU).
* replay buffer 50,000 transitions (about 100 episodes); learning_starts 1,000 (a few
  random episodes before the first update); hard target-network update every 500 env steps.
* epsilon-greedy exploration from 1.0 to 0.05 over the first `exploration_steps` = 10,000
  env steps, in absolute steps: SB3 expresses it as exploration_fraction of the budget,
  so it is set to exploration_steps / step_budget (more than 1 when the budget is smaller:
  epsilon then never reaches 0.05); runs with different budgets follow the same schedule.

Determinism: given the seed, SB3's set_random_seed seeds Python's random, numpy and torch,
the action space (random actions while epsilon-greedy explores) and the environment's first
reset; torch runs on the CPU with one thread, and MuJoCo stepping is deterministic.  The
greedy evaluations draw no random numbers and use their own environment, so they do not
perturb training.  On one machine with the same package versions a run is bit-for-bit
reproducible (same episodes, steps, convergence episode, path lengths; checked by
tests/test_dqn.py); wall times are not.  Across machines, CPU instruction sets or
torch / MuJoCo / numpy versions the floating-point results (and so the learned policy)
may differ: the order of reductions in torch's CPU kernels and MuJoCo's is not fixed by
a seed.  torch.use_deterministic_algorithms is not forced (it changes no CPU kernel used
by an MLP).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time

import numpy as np

BENCH_HINT = ("pip install torch==2.13.0 first (the pinned CPU wheel), then "
              "pip install -e '.[bench]'")

DEFAULT_DQN = {
    "learning_rate": 1e-3,
    "buffer_size": 50_000,
    "learning_starts": 1_000,
    "batch_size": 64,
    "gamma": 0.95,
    "train_freq": 4,
    "gradient_steps": 1,
    "target_update_interval": 500,
    "exploration_initial_eps": 1.0,
    "exploration_final_eps": 0.05,
    "exploration_steps": 10_000,  # not an SB3 argument: becomes exploration_fraction
    "max_grad_norm": 10.0,
    "net_arch": [64, 64],  # becomes policy_kwargs["net_arch"]
}


class DQNUnavailable(RuntimeError):
    """torch / stable-baselines3 / gymnasium are not installed (the optional 'bench' extra)."""


def _import_sb3():
    try:
        import gymnasium  # noqa: F401
        import stable_baselines3
        import torch
    except ImportError as e:
        raise DQNUnavailable(f"the DQN baseline needs torch and stable-baselines3 ({e.name} "
                             f"is missing): {BENCH_HINT}") from None
    return torch, stable_baselines3


def _greedy_episode(model, env) -> dict:
    obs, info = env.reset()
    ret = 0.0
    while True:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(int(action))
        ret += reward
        if terminated or truncated:
            break
    return {"steps": info["steps"], "return": ret, "outcome": info["outcome"],
            "success": info["outcome"] == "success",
            "collision": info["outcome"] == "collision", "path_length": info["path_length"]}


def _recorder(env):
    """`env` wrapped to keep the MuJoCo states of its episodes as training.rollout.Rollout objects:
    `.finished` is the last finished episode (SB3's vector env resets right after the
    last step, so the states are taken as the steps happen)."""
    import gymnasium

    from ..training.rollout import Rollout

    class Recorder(gymnasium.Wrapper):
        current = finished = None

        def reset(self, **kwargs):
            out = self.env.reset(**kwargs)
            self.current = Rollout()
            self.current.record_state(self.env.unwrapped.physics)
            return out

        def step(self, action):
            out = self.env.step(action)
            ro = self.current
            ro.action.append(int(action))
            ro.reward.append(float(out[1]))
            ro.record_state(self.env.unwrapped.physics)
            if out[2] or out[3]:
                ro.outcome = out[4]["outcome"] or "timeout"
                self.finished = ro
            return out

    return Recorder(env)


def _run_config(sc, seed, step_budget, eval_every, env_options, cfg, policy_kwargs, explore,
                actions) -> dict:
    """config.toml of a DQN run directory (scalars and strings, as config.to_toml writes)."""
    from ..config import ENV_DEFAULTS

    agent = {k: v for k, v in cfg.items() if isinstance(v, (bool, int, float, str))}
    agent.update(actions=actions, exploration_steps=explore,
                 net_arch=" ".join(str(n) for n in policy_kwargs.get("net_arch", ())))
    return {"algo": "dqn", "scenario": str(sc.path), "episodes": 0, "seed": seed,
            "env": {**ENV_DEFAULTS, **env_options}, "agent": agent,
            "train": {"greedy_eval": eval_every == 1, "save_trajectories": True,
                      "step_budget": int(step_budget), "eval_every_episodes": eval_every}}


def _feature_view(env, features: dict):
    """`env` whose observations are the ELM learners' feature vector (agents.features
    .FeatureMap with these [agent] settings) instead of the flat observation: the control
    that gives DQN exactly what Q-OSELM sees."""
    import gymnasium

    from ..learn.agents.features import feature_map
    from ..world.robot import beam_angles

    e = env.unwrapped
    n = e.observation_space.shape[0] - 3
    opts = e.env_options
    fmap = feature_map(features, beam_angles(opts["n_beams"], opts["fov"]), opts["cutoff"])

    class Features(gymnasium.ObservationWrapper):
        def __init__(self, inner):
            super().__init__(inner)
            self.observation_space = gymnasium.spaces.Box(-1.0, 1.0, (fmap.n_features,),
                                                          np.float32)

        def observation(self, obs):
            o = np.asarray(obs, np.float64)
            return fmap({"ranges": o[:n], "goal": o[n:]}).astype(np.float32)

    return Features(env)


def _check_arguments(step_budget: int, eval_every_episodes: int) -> None:
    if step_budget < 1:
        raise ValueError(f"step_budget must be at least 1, got {step_budget}")
    if eval_every_episodes < 1:
        raise ValueError(f"eval_every_episodes must be at least 1, got {eval_every_episodes}")


def _dqn_settings(dqn_kwargs: dict | None, step_budget: int) -> tuple[dict, dict, int]:
    """(the stable_baselines3.DQN arguments, its policy_kwargs, exploration_steps): DEFAULT_DQN
    with the overrides, exploration_steps turned into SB3's exploration_fraction of the budget
    (more than 1 is fine) and net_arch into policy_kwargs["net_arch"]."""
    cfg = {**DEFAULT_DQN, **(dqn_kwargs or {})}
    explore = cfg.pop("exploration_steps")
    net_arch = cfg.pop("net_arch")
    cfg.setdefault("exploration_fraction", explore / step_budget)  # > 1 is fine
    policy_kwargs = dict(cfg.pop("policy_kwargs", None) or {})
    policy_kwargs.setdefault("net_arch", list(net_arch))
    return cfg, policy_kwargs, explore


def _open_run_dir(run_dir, config: dict, held: contextlib.ExitStack):
    """The RunDir at `run_dir` (None: none), created with `config` (an existing run there is
    replaced) while its writer lock is held; the lock is entered on `held` and stays held
    until `held` closes."""
    if run_dir is None:
        return None
    from ..training.rundir import RunDir

    run = RunDir(run_dir)
    try:
        run.path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RuntimeError(f"{run.path}: cannot create: {e.strerror or e}") from None
    held.enter_context(run.lock("dqn"))
    try:
        run.create(config, force=True)
    except BaseException:
        held.close()
        raise
    return run


def _make_envs(sc, actions: str, env_options: dict, features: dict | None, seed: int):
    """(train_env, eval_env, train_recorder, eval_recorder): two instances of the task's
    Gymnasium face, each recorded (_recorder), seen through the ELM learners' features when
    `features` is given; the greedy one is reset once with seed + 1 (only its start noise
    draws from that generator)."""
    from ..world.gym import QoselmEnv

    train_env = train_recorder = _recorder(QoselmEnv(sc, actions=actions, **env_options))
    eval_env = eval_recorder = _recorder(QoselmEnv(sc, actions=actions, **env_options))
    if features is not None:  # the ELM learners' inputs (a control, not the default)
        train_env = _feature_view(train_recorder, features)
        eval_env = _feature_view(eval_env, features)
    eval_env.reset(seed=seed + 1)  # only start noise draws from it
    return train_env, eval_env, train_recorder, eval_recorder


def _path_error(path_length: float, shortest: float, success: bool) -> float | None:
    """Path length / shortest - 1 of a successful episode (None otherwise)."""
    return path_length / shortest - 1.0 if success else None


def _training_row(episode: int, info: dict, ret: float, epsilon: float, shortest: float) -> dict:
    """The metrics of a finished training episode from the env's last info.

    Not rollout.episode_metrics(recorder.finished): the return here is the sum of the
    rewards as SB3's vector env hands them on (float32), and the path length is the env's
    running sum (info["path_length"]); episode_metrics would sum the float64 rewards and
    recompute the length from the poses, which differ in the last bits."""
    outcome = info["outcome"]
    return {"episode": episode, "shortest_length": shortest, "epsilon": epsilon,
            "steps": info["steps"], "return": ret, "success": outcome == "success",
            "collision": outcome == "collision", "timeout": outcome == "timeout",
            "path_length": info["path_length"],
            "path_error": _path_error(info["path_length"], shortest, outcome == "success")}


def _greedy_columns(g: dict, shortest: float) -> dict:
    """The greedy_* metrics of a greedy episode (_greedy_episode's dict)."""
    return {"greedy_steps": g["steps"], "greedy_return": g["return"],
            "greedy_success": g["success"], "greedy_collision": g["collision"],
            "greedy_path_length": g["path_length"],
            "greedy_path_error": _path_error(g["path_length"], shortest, g["success"])}


class GreedyEval:
    """The per-step hook of model.learn (SB3 wraps a callable in its ConvertCallback).

    It sums each training episode's reward; at the end of every training episode it writes
    the episode's row, runs a greedy episode on `eval_env` after every
    `eval_every_episodes`-th one, saves the episode to `run` (a RunDir, or None), and stops
    training (returns False) once train.CONVERGENCE_RUN consecutive greedy evaluations
    succeed.
    After learn: rows, eval_steps (env steps of the greedy episodes), converged_at (the
    1-based training episode of the first of those successes, or None) and known_at (the
    episode when convergence became known)."""

    def __init__(self, model, eval_env, recorders: tuple, shortest: float,
                 eval_every_episodes: int, run, pbar, progress: bool, t0: float):
        self.model = model
        self.eval_env = eval_env
        self.train_recorder, self.eval_recorder = recorders
        self.shortest = shortest
        self.eval_every = eval_every_episodes
        self.run = run
        self.pbar = pbar
        self.progress = progress
        self.t0 = self.last_t = t0
        self.rows: list[dict] = []
        self.evals: list[int] = []  # the training episodes followed by a greedy one
        self.eval_steps = 0
        self.greedy_run = 0  # consecutive greedy successes so far
        self.converged_at = self.known_at = None
        self.ret = 0.0  # return of the training episode under way

    def __call__(self, locals_: dict, globals_: dict) -> bool:
        self.ret += float(locals_["rewards"][0])
        self.pbar.update(1)
        if not locals_["dones"][0]:
            return True
        row = self._finish_episode(locals_["infos"][0])
        self._save(row)
        self._report(row, locals_["infos"][0]["outcome"])
        return not self._converged(row["episode"])

    def _finish_episode(self, info: dict) -> dict:
        """The row of the training episode that just ended, with its greedy evaluation."""
        row = _training_row(len(self.rows) + 1, info, self.ret,
                            float(self.model.exploration_rate), self.shortest)
        self.ret = 0.0
        if row["episode"] % self.eval_every == 0:
            g = _greedy_episode(self.model, self.eval_env)
            self.eval_steps += g["steps"]
            row.update(_greedy_columns(g, self.shortest))
            self.evals.append(row["episode"])
            self.greedy_run = self.greedy_run + 1 if g["success"] else 0
        now = time.perf_counter()
        row["env_steps"] = int(self.model.num_timesteps)
        row["elapsed_s"] = now - self.t0
        row["wall_s"] = now - self.last_t
        self.last_t = now
        self.rows.append(row)
        return row

    def _save(self, row: dict) -> None:
        """The episode's states, metrics.csv so far and status.json, in the run directory."""
        if self.run is None:
            return
        greedy = self.eval_recorder.finished if "greedy_steps" in row else None
        self.run.save_episode(row["episode"], {"train": self.train_recorder.finished,
                                               "greedy": greedy})
        self.run.write_metrics(self.rows)
        self.run.write_status(len(self.rows), len(self.rows) + 1)

    def _report(self, row: dict, outcome) -> None:
        """The progress bar's postfix, and the --progress line on stderr."""
        self.pbar.set_postfix(episodes=len(self.rows), greedy_run=self.greedy_run,
                              refresh=False)
        if self.progress:
            print(f"ep {row['episode']:4d} steps {row['env_steps']:7d} "
                  f"eps {row['epsilon']:.2f} train {outcome or 'timeout':9s} "
                  f"greedy {row.get('greedy_steps', '-')!s:>4} "
                  f"{'ok' if row.get('greedy_success') else '--'} run {self.greedy_run}",
                  file=sys.stderr, flush=True)

    def _converged(self, episode: int) -> bool:
        from ..training.train import CONVERGENCE_RUN  # the ELM learners' definition

        if self.greedy_run < CONVERGENCE_RUN:
            return False
        self.converged_at = self.evals[-CONVERGENCE_RUN]
        self.known_at = episode
        return True


def _result(sc, seed, step_budget, eval_every_episodes, actions, env_options, dqn_settings,
            versions, cb: GreedyEval, total_steps: int, total_wall: float) -> dict:
    """run_dqn's result dict (documented there).

    The counts come from train.summarize (the same definitions as the ELM learners' runs);
    the convergence is the callback's: it counts consecutive greedy *evaluations*, so with
    eval_every_episodes > 1 it differs from summarize's converged_at (consecutive rows),
    and it is what stopped training."""
    from ..training.train import summarize

    rows, conv, known = cb.rows, cb.converged_at, cb.known_at
    s = summarize(rows)
    by_ep = {r["episode"]: r for r in rows}
    return {
        "algo": "dqn",
        "scenario": sc.name,
        "seed": seed,
        "step_budget": int(step_budget),
        "converged": conv is not None,
        "converged_at_episode": conv,
        "env_steps_to_convergence": None if known is None else by_ep[known]["env_steps"],
        "env_steps_at_convergence_episode": None if conv is None else by_ep[conv]["env_steps"],
        "wall_s_to_convergence": None if known is None else by_ep[known]["elapsed_s"],
        "wall_s_at_convergence_episode": None if conv is None else by_ep[conv]["elapsed_s"],
        "path_error_at_convergence": None if conv is None else by_ep[conv]["greedy_path_error"],
        "shortest_length": cb.shortest,
        "episodes": s["episodes"],
        "greedy_successes": s["greedy_successes"],
        "train_successes": s["train_successes"],
        "first_greedy_success": s["first_greedy_success"],
        "total_env_steps": total_steps,
        "eval_env_steps": cb.eval_steps,
        "total_wall_s": total_wall,
        "eval_every_episodes": eval_every_episodes,
        "actions": actions,
        "env_options": env_options,
        "dqn": dqn_settings,
        "versions": versions,
        "rows": rows,
    }


def run_dqn(scenario="paper_fig7", seed: int = 0, step_budget: int = 100_000,
            eval_every_episodes: int = 1, env_options: dict | None = None,
            dqn_kwargs: dict | None = None, actions: str = "arc3",
            progress: bool = False, run_dir=None, bar: bool = False,
            features: dict | None = None) -> dict:
    """Train SB3 DQN until the greedy evaluations converge or `step_budget` env steps.

    scenario: a shipped name or MJCF path.  env_options: [env]-section options
    (config.ENV_DEFAULTS keys and units).  dqn_kwargs: overrides of DEFAULT_DQN, or any
    other stable_baselines3.DQN argument.  eval_every_episodes: a greedy episode after every
    k-th training episode (1 = the project's protocol); convergence counts consecutive
    evaluations.  progress: print one line per training episode to stderr.  bar: a
    progress bar over the step budget on stderr.  run_dir: also write a run directory
    there (config.toml with algo "dqn", metrics.csv, episodes/NNNNNN.npz with the MuJoCo
    states of the training and greedy episodes, status.json), which `qoselm-mj render`
    and `report` accept; an existing run directory there is replaced.  It holds no
    checkpoint: the network is not saved, so it cannot be resumed or rolled out again.

    Returns a dict: converged, converged_at_episode (1-based training episode of the first
    of the 5 successful evaluations), env_steps_to_convergence (training env steps when the
    5th success was observed: when convergence became known), env_steps_at_convergence_
    episode (at the end of episode converged_at_episode), the same two for wall seconds
    (wall_s_to_convergence, wall_s_at_convergence_episode; measured from the start of
    learning, greedy episodes included), path_error_at_convergence (greedy path length of
    that episode / shortest - 1), total_env_steps, eval_env_steps, total_wall_s, episodes,
    greedy_successes, shortest_length, rows (one dict per training episode, with the
    key names of rollout.episode_metrics, so train.summarize(rows) applies when
    eval_every_episodes is 1), and the settings used.
    """
    _check_arguments(step_budget, eval_every_episodes)
    torch, sb3 = _import_sb3()
    from stable_baselines3 import DQN
    from threadpoolctl import threadpool_limits
    from tqdm import tqdm

    from ..world.scenario import load_scenario

    sc = load_scenario(scenario) if not hasattr(scenario, "shortest") else scenario
    shortest = float(sc.shortest.length)
    env_options = dict(env_options or {})
    cfg, policy_kwargs, explore = _dqn_settings(dqn_kwargs, step_budget)
    held = contextlib.ExitStack()  # the run directory's writer lock, for the whole run
    run = _open_run_dir(run_dir, _run_config(sc, seed, step_budget, eval_every_episodes,
                                             env_options, cfg, policy_kwargs, explore,
                                             actions), held)
    pbar = tqdm(total=int(step_budget), desc=f"dqn {sc.name} seed {seed}", unit="step",
                dynamic_ncols=True, disable=not bar, file=sys.stderr)
    prev_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with threadpool_limits(1):
            train_env, eval_env, train_rec, eval_rec = _make_envs(sc, actions, env_options,
                                                                  features, seed)
            model = DQN("MlpPolicy", train_env, policy_kwargs=policy_kwargs, seed=seed,
                        device="cpu", verbose=0, **cfg)
            t0 = time.perf_counter()
            cb = GreedyEval(model, eval_env, (train_rec, eval_rec), shortest,
                            eval_every_episodes, run, pbar, progress, t0)
            model.learn(total_timesteps=int(step_budget), callback=cb, progress_bar=False)
            total_wall = time.perf_counter() - t0
            total_steps = int(model.num_timesteps)
        if run is not None:
            run.write_status(len(cb.rows), len(cb.rows))  # finished: converged or budget spent
    finally:
        torch.set_num_threads(prev_threads)
        pbar.close()
        held.close()
    return _result(sc, seed, step_budget, eval_every_episodes, actions, env_options,
                   {**cfg, "policy_kwargs": policy_kwargs, "exploration_steps": explore},
                   {"torch": torch.__version__, "stable_baselines3": sb3.__version__},
                   cb, total_steps, total_wall)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m qoselm_mj.experiments.dqn",
                                description="SB3 DQN baseline on a qoselm-mj scenario")
    p.add_argument("--scenario", default="paper_fig7")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--budget", type=int, default=100_000, help="training env steps")
    p.add_argument("--eval-every", type=int, default=1)
    p.add_argument("--progress", action="store_true", help="one line per episode (stderr)")
    p.add_argument("--json", action="store_true", help="print the full result as JSON")
    p.add_argument("--out", help="also write the full result as JSON to this file")
    a = p.parse_args(argv)
    try:
        res = run_dqn(a.scenario, a.seed, a.budget, a.eval_every, progress=a.progress)
    except DQNUnavailable as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if a.out:
        from ..fileio import write_text

        write_text(a.out, json.dumps(res, indent=1))
    if a.json:
        print(json.dumps(res, indent=1))
    else:
        s = {k: v for k, v in res.items() if k not in ("rows", "dqn", "env_options")}
        print(json.dumps(s, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
