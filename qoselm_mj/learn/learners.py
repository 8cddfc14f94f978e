"""The learners as a library, in the shape of Stable-Baselines3's algorithms.

    import gymnasium
    from qoselm_mj import QOSELM

    env = gymnasium.make("CartPole-v1")
    model = QOSELM(env, seed=0)                # hyper-parameters: the [agent] keys
    model.learn(total_timesteps=50_000)
    obs, info = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    model.save("cartpole_qoselm")              # cartpole_qoselm.npz (statefile, no pickle)
    model = QOSELM.load("cartpole_qoselm")     # predicts without an environment

`QOSELM`, `PSOELM`, `TabularTD` (and `PSOELMBatch`, the batch reading of PSO-ELM) wrap the
agents of `qoselm_mj.learn.agents`.  Environments (their specs and adapters:
`qoselm_mj.learn.envs`):

* a Gymnasium env with a ``Box`` observation (any shape, flattened) and ``Discrete``
  actions.  The learners' input is the observation scaled to [-1, 1]: linearly from the
  space's bounds where they are finite (below 1e6 in magnitude), by running
  standardisation elsewhere (mean and variance of the training observations, +-5 standard
  deviations spanning [-1, 1]); the statistics are part of the learned state and frozen
  outside training steps, and the agent's stored transitions follow them when they change
  (`agents.features.BoxScaler`).  `TabularTD` cuts each scaled
  input into ``bearing_bins`` equal bins (default 6 here; bins ** dimensions states,
  `agents.features.BoxDiscretizer`).  The first reset is seeded with the learner's seed.
* the robot task: the dm_env of `qoselm_mj.load` (``predict`` returns the wheel speeds
  for ``env.step``) or its Gymnasium face `qoselm_mj.gym.QoselmEnv` (``predict`` returns
  the action index).  The learners see the robot's sector features (or the TD table's
  state) as in ``qoselm-mj train``, which runs its episodes through this class.

Hyper-parameters are the ``[agent]`` keys of the algorithm, with their defaults and checks
(`qoselm_mj.learn.options`, which `qoselm_mj.config` reads); an unknown key or a bad value
is a `ConfigError`.  On a
generic env a few defaults differ from the robot's (`BOX_DEFAULTS`: CartPole needs a
longer horizon and a more nonlinear hidden layer; see README) and the robot's sensing
keys (`ROBOT_ONLY`) do not apply.

One training episode (`Learner.run_episode`) is: an episode from a reset that learns from
every step, the agent's end of episode (refit, swarm search, epsilon schedule), and, with
``greedy_eval`` (default on the robot task, the project's protocol; off elsewhere), one
greedy evaluation episode that learns nothing.  ``learn`` repeats it; ``qoselm-mj train``
calls it with recorders for the run directory.  `play_episode` is the one episode loop.
"""

from __future__ import annotations

import contextlib
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import ConfigError, defaults, merge, validate
from .agents import ActionSet, make_agent
from .envs import (
    DiscreteActions,
    EnvSpec,
    GymEnv,
    LearnerError,
    RobotDmEnv,
    describe,
    env_spec,
    same_spec,
    saved_spec,
)

LEARNER_FORMAT = "qoselm-mj-learner"
LEARNER_VERSION = 1

# Defaults for a generic environment where the robot's do not transfer (measured on
# CartPole-v1, tuning seeds 100-114; README "Use the learners in Python").  max_samples:
# the refit's store holds every transition of a 50,000-step learn(); with 3000 the rare
# failures left it once the pole stayed up, the refit forgot them and the learned policy
# collapsed (README, "Keeping what it learned").
_BOX_ELM = {"n_hidden": 64, "weight_scale": 6.0, "gamma": 0.99, "trace_lambda": 0.8,
            "max_samples": 50_000}
BOX_DEFAULTS = {
    "q-oselm": _BOX_ELM,
    # PSO-ELM keeps the 3000 samples: its swarm's fitness refits on all of them for every
    # particle and iteration (the stability fix was measured for Q-OSELM only).
    "pso-elm": {**_BOX_ELM, "weight_bound": 6.0, "max_samples": 3000},
    "pso-elm-batch": {"gamma": 0.99, "weight_bound": 6.0},
    "q-oselm-loo": {**_BOX_ELM, "n_hidden": 256},
    "q-oselm-ensemble": _BOX_ELM,
    "td": {"gamma": 0.99, "bearing_bins": 6},
}
# Named generic settings of QOSELM measured beside the defaults on CartPole-v1 (README
# "Keeping what it learned", third round): QOSELM(env, **BOX_SETTINGS[name]).
# "issue17-round3": the refit's targets no lower than the return each stored episode
# earned (return_floor "auto": cut episodes too while no reward is negative), exploration
# that does not end and 128 nodes.  "issue17-round3-gamma": the same with gamma 0.995
# (the cart's drift off the track is felt from further away).
_ROUND3 = {"n_hidden": 128, "epsilon_end": 0.05, "return_floor": "auto"}
BOX_SETTINGS = {
    "issue17-round3": _ROUND3,
    "issue17-round3-gamma": {**_ROUND3, "gamma": 0.995},
}
# [agent] keys that describe the robot's sensing and actions: meaningless on a generic env.
ROBOT_ONLY = ("actions", "features", "n_sectors", "sector_span", "near", "range_near",
              "range_mid")
# [agent] keys that fix the shape of the learned state (a saved learner keeps them).
STRUCTURAL_AGENT = ("actions", "features", "n_sectors", "sector_span", "near", "n_hidden",
                    "activation", "max_samples", "bearing_bins", "range_near", "range_mid",
                    "n_members")


@contextlib.contextmanager
def one_blas_thread():
    """numpy's and scipy's OpenBLAS each default to all cores and fight; use one."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        yield


# ------------------------------------------------------------------------------ the loop

@dataclass
class Episode:
    """One episode played by `play_episode`."""

    steps: int = 0
    reward: float = 0.0  # the undiscounted return
    terminated: bool = False  # ended in a terminal state (no future)
    truncated: bool = False  # cut by the environment's time limit (bootstraps)
    cut: bool = False  # cut by learn()'s step budget (bootstraps)
    outcome: str | None = None  # the robot task's "success" / "collision" / "timeout"
    record: object = None  # the recorder, if one was given


def play_episode(env, agent, *, learn: bool, greedy: bool, recorder=None, observe=None,
                 max_steps: int | None = None, on_step=None) -> Episode:
    """One episode from a reset: the episode loop of every learner and of qoselm-mj train.

    env: an adapter (RobotDmEnv, GymEnv).  learn: update the agent from each transition.
    greedy: act greedily (no exploration, no random numbers).  observe: called with each
    observation before the agent sees it (the input scaler's running statistics).
    max_steps: end the episode after this many steps (a cut that bootstraps, like a time
    limit).  recorder: an object with begin(env), step(env, action, reward),
    record_q(values) (the agent's Q values at each decision, before it learns from the
    step) and end(outcome); returned in Episode.record.  on_step: called after each step
    (after learning from it); returning False ends the episode there (a cut that
    bootstraps), as an SB3 callback's on_step stops training.
    """
    ep = Episode(record=recorder)
    obs = env.reset()
    if observe is not None:
        observe(obs)
    if recorder is not None:
        recorder.begin(env)
    action = agent.act(obs, greedy=greedy)
    if recorder is not None:
        recorder.record_q(agent.q_values(obs))
    command = agent.actions.command
    while True:
        next_obs, reward, terminal, last = env.step(command(action))
        ep.steps += 1
        ep.reward += float(reward)
        if observe is not None:
            observe(next_obs)
        if recorder is not None:
            recorder.step(env, action, reward)
        cut = not last and max_steps is not None and ep.steps >= max_steps
        next_action = None if terminal else agent.act(next_obs, greedy=greedy)
        if recorder is not None and not last:
            recorder.record_q(agent.q_values(next_obs))
        if learn:
            agent.learn(obs, action, reward, next_obs, terminal, next_action)
        if on_step is not None and on_step() is False and not last:
            cut = True
        if last or cut:
            break
        obs, action = next_obs, next_action
    ep.terminated, ep.truncated, ep.cut = bool(terminal), bool(last and not terminal), cut
    ep.outcome = env.outcome(terminal, last)
    if recorder is not None:
        recorder.end(ep.outcome)
    return ep


@dataclass
class EpisodeInfo:
    """One training episode of `Learner.run_episode` (what learn()'s callback receives)."""

    episode: int  # training episodes finished, this one included
    epsilon: float  # the exploration rate it ran with
    train: Episode
    greedy: Episode | None  # the greedy evaluation episode after it (greedy_eval)
    stats: dict = field(default_factory=dict)  # the agent's end_episode(): td_error, ...
    num_timesteps: int = 0  # training env steps so far
    wall_s: float = 0.0


class _Evaluator:
    """learn()'s built-in evaluation: greedy episodes on an eval env every eval_freq steps."""

    def __init__(self, learner, env, eval_freq, n_episodes, save_path):
        for name, v in (("eval_freq", eval_freq), ("n_eval_episodes", n_episodes)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"learn: {name} must be a positive integer, got {v!r}")
        spec = env_spec(env)
        if not same_spec(spec, learner.spec):
            raise LearnerError(f"learn: eval_env has {describe(spec)}; the learner learns on "
                               f"{describe(learner.spec)}")
        self.adapter = (RobotDmEnv(env) if spec.robot_dm_env
                        else GymEnv(env, learner.seed + 10_000))
        self.learner = learner
        self.freq, self.n = int(eval_freq), int(n_episodes)
        self.next = learner.num_timesteps + self.freq
        self.save_path = None if save_path is None else Path(save_path)
        learner.evaluations = []
        learner.best_mean_reward = -np.inf
        self.best_tree = None

    def due(self, steps: int) -> bool:
        now = self.learner.num_timesteps
        if now < self.next:
            return False
        while self.next <= now:
            self.next += self.freq
        return True

    def evaluate(self, episode: int) -> float:
        m = self.learner
        eps = [play_episode(self.adapter, m.agent, learn=False, greedy=True)
               for _ in range(self.n)]
        r = np.array([e.reward for e in eps])
        mean = float(r.mean())
        m.evaluations.append({"timesteps": int(m.num_timesteps), "episode": int(episode),
                              "mean_reward": mean, "std_reward": float(r.std()),
                              "mean_length": float(np.mean([e.steps for e in eps]))})
        if mean > m.best_mean_reward:
            m.best_mean_reward = mean
            self.best_tree = m._tree()
            if self.save_path is not None:
                self.save_path.mkdir(parents=True, exist_ok=True)
                m.save(self.save_path / "best_model")
        return mean


def _sb3_callback(callback):
    """An SB3 callback (or a list of them, as SB3 takes) ready to drive, or None."""
    if isinstance(callback, (list, tuple)) and callback and all(
            hasattr(c, "init_callback") for c in callback):
        from stable_baselines3.common.callbacks import CallbackList

        return CallbackList(list(callback))
    if hasattr(callback, "init_callback") and hasattr(callback, "on_step"):
        return callback
    return None


# ------------------------------------------------------------------------------ learners

# The most inputs (a generic Box observation's size) a learner takes: an ELM's hidden layer
# and PSO's particles grow with it.  Measured on 2 EPYC cores, 30 steps: PSO-ELM 5 s with
# 4 inputs, 34 s with 1024; Q-OSELM 0.09 s with 1024.
MAX_BOX_INPUTS = {"pso-elm": 128, "pso-elm-batch": 128}
MAX_BOX_INPUTS_DEFAULT = 4096


class Learner:
    """An SB3-shaped learner around one of the project's agents (see the module docstring).

    Learner(env, seed=0, greedy_eval=None, **hyper).  Attributes: agent (the
    qoselm_mj.learn.agents agent), hyper (every [agent] setting), seed, num_timesteps (training
    env steps), ep_info_buffer (the last 100 training episodes as SB3's {"r", "l", "t"}),
    env (the environment or None).
    """

    algo = ""
    # Box inputs: map the stored transitions to the scaler's new statistics after each
    # episode (False: keep them as scaled when stored, the behaviour before; an ablation).
    rescale_stored = True

    def __init__(self, env, seed: int | None = 0, greedy_eval: bool | None = None, **hyper):
        if env is None:
            raise LearnerError(f"{type(self).__name__}: needs an environment (use "
                               f"{type(self).__name__}.load(path) to predict without one)")
        spec = env_spec(env)
        cfg = self._resolve(spec, seed, hyper)
        self._setup(spec, cfg["seed"], cfg["agent"], greedy_eval)
        self._set_env(env, seed=self.seed)

    # -- construction ----------------------------------------------------------------------

    @classmethod
    def _resolve(cls, spec: EnvSpec, seed, hyper: dict, base: dict | None = None) -> dict:
        """A checked configuration: the algorithm's defaults (BOX_DEFAULTS on a generic
        env, or `base`), then `hyper`; ConfigError naming the learner on any problem."""
        name = cls.__name__
        if seed is None:
            seed = int(np.random.SeedSequence().entropy % 2**32)
        cfg = defaults(cls.algo)
        if spec.is_box:
            cfg["agent"].update(BOX_DEFAULTS.get(cls.algo, {}))
            robot_only = sorted(set(hyper) & set(ROBOT_ONLY))
            if robot_only:
                raise ConfigError(f"{name}: {', '.join(robot_only)} apply to the robot task "
                                  f"only (a generic env's actions and inputs are its own)")
        else:
            cfg["env"].update(n_beams=spec.n_beams, fov=spec.fov, cutoff=spec.cutoff)
            if spec.actions is not None:  # the Gymnasium face has its own action set
                cfg["agent"]["actions"] = spec.actions
        if base is not None:  # a saved learner's settings (checked like any others)
            cfg = merge(cfg, {"agent": base}, name)
        cfg = merge(cfg, {"seed": seed, "agent": dict(hyper)}, name)
        if spec.is_robot and spec.actions not in (None, cfg["agent"]["actions"]):
            raise ConfigError(f"{name}: actions = {cfg['agent']['actions']!r}, but the "
                              f"environment's action set is {spec.actions!r}")
        try:
            validate(cfg)
        except ConfigError as e:
            raise ConfigError(f"{name}: {e}") from None
        return cfg

    def _setup(self, spec: EnvSpec, seed: int, agent_cfg: dict, greedy_eval, agent=None):
        self.spec = spec
        self.seed = int(seed)
        self.hyper = dict(agent_cfg)
        self.greedy_eval = spec.is_robot if greedy_eval is None else bool(greedy_eval)
        self.scaler = None
        if agent is None:
            agent = self._build_agent(spec, agent_cfg, self.seed)
        self.agent = agent
        self.num_timesteps = 0
        self.ep_info_buffer = deque(maxlen=100)
        self.env = self._adapter = None
        self._explore_rng = np.random.default_rng([self.seed, 1])  # predict(deterministic=False)

    def _build_agent(self, spec: EnvSpec, cfg: dict, seed: int):
        from ..world.robot import beam_angles
        from .agents.features import (
            BoxDiscretizer,
            BoxScaler,
            FlatRobotInputs,
            discretizer,
            feature_map,
        )

        if spec.is_box:
            n_in = int(np.prod(spec.shape))
            top = MAX_BOX_INPUTS.get(self.algo, MAX_BOX_INPUTS_DEFAULT)
            if n_in > top:
                raise ConfigError(f"{type(self).__name__}: an observation of shape "
                                  f"{tuple(spec.shape)} is {n_in} inputs; it takes at most "
                                  f"{top} (its search grows with the inputs: 30 steps took "
                                  f"PSO-ELM 34 s at 1024 inputs); give it features or a "
                                  f"downsampling wrapper")
            self.scaler = BoxScaler(spec.low, spec.high)
            try:
                inputs = (BoxDiscretizer(self.scaler, cfg["bearing_bins"]) if self.algo == "td"
                          else self.scaler)
                return make_agent(self.algo, cfg, np.zeros(0), 1.0, seed, inputs,
                                  DiscreteActions(spec.n_actions, spec.start))
            except ValueError as e:
                raise ConfigError(f"{type(self).__name__}: {e}") from None
        n, fov, cutoff = spec.n_beams, spec.fov, spec.cutoff
        angles = beam_angles(n, fov)
        inputs = actions = None
        if spec.face == "gym":  # the flat observation: split into the dm_env's dict
            inner = (discretizer(cfg, angles, cutoff) if self.algo == "td" else
                     feature_map(cfg, angles, cutoff))
            inputs = FlatRobotInputs(inner, n)
            actions = DiscreteActions(len(ActionSet(cfg["actions"])))  # the env takes indices
        return make_agent(self.algo, cfg, angles, cutoff, seed, inputs, actions)

    @classmethod
    def _make(cls, spec, seed, agent_cfg, greedy_eval=None, env=None, agent=None):
        self = cls.__new__(cls)
        self._setup(spec, seed, agent_cfg, greedy_eval, agent)
        if env is not None:
            self._set_env(env, seed=None)
        return self

    # -- environment -----------------------------------------------------------------------

    def _set_env(self, env, seed):
        spec = env_spec(env)
        if not same_spec(spec, self.spec):
            raise LearnerError(f"{type(self).__name__}: learned on {describe(self.spec)}; "
                               f"this environment has {describe(spec)}")
        self.env = env
        self._adapter = RobotDmEnv(env) if spec.robot_dm_env else GymEnv(env, seed)

    def set_env(self, env) -> None:
        """Learn or evaluate on another environment of the same kind and spaces (its next
        episode starts with a reset; it is not reseeded)."""
        self._set_env(env, seed=None)

    def get_env(self):
        return self.env

    def _observe(self):
        return self.scaler.observe if self.scaler is not None else None

    # -- learning --------------------------------------------------------------------------

    def run_episode(self, max_steps: int | None = None, recorder=None,
                    on_step=None) -> EpisodeInfo:
        """One training episode, the agent's end of episode, and (greedy_eval) the greedy
        evaluation episode.  recorder: a class whose instances record each episode (see
        play_episode), as qoselm-mj train records the run directory's trajectories.
        on_step: called after each training step with num_timesteps already counting it;
        returning False cuts the episode there."""
        if self._adapter is None:
            raise LearnerError(f"{type(self).__name__}: no environment to learn on (pass "
                               f"env to load() or call set_env())")
        t0 = time.perf_counter()
        agent = self.agent
        eps = agent.epsilon
        start = self.num_timesteps
        hook = None
        if on_step is not None:
            def hook():
                self.num_timesteps += 1
                return on_step()
        train = play_episode(self._adapter, agent, learn=True, greedy=False,
                             recorder=recorder() if recorder else None,
                             observe=self._observe(), max_steps=max_steps, on_step=hook)
        if self.scaler is not None:  # the inputs' running statistics, for the next episodes;
            mem = getattr(agent, "memory", None)  # the stored inputs follow the new scaling
            self.scaler.refresh(() if mem is None or not self.rescale_stored
                                else (mem.X[:mem.n], mem.X2[:mem.n]))
        agent.set_outcome(train.outcome)
        stats = agent.end_episode()
        greedy = None
        if self.greedy_eval:
            greedy = play_episode(self._adapter, agent, learn=False, greedy=True,
                                  recorder=recorder() if recorder else None)
        self.num_timesteps = start + train.steps
        wall = time.perf_counter() - t0
        self.ep_info_buffer.append({"r": train.reward, "l": train.steps, "t": wall})
        return EpisodeInfo(episode=agent.episode, epsilon=eps, train=train, greedy=greedy,
                           stats=stats, num_timesteps=self.num_timesteps, wall_s=wall)

    def learn(self, total_timesteps: int | None = None, episodes: int | None = None,
              callback=None, progress_bar: bool = False, *, eval_env=None,
              eval_freq: int = 10_000, n_eval_episodes: int = 5,
              stop_at_reward: float | None = None, best_model_save_path=None,
              restore_best: bool = False):
        """Train for `total_timesteps` environment steps and/or `episodes` training episodes
        (whichever ends first; greedy evaluation steps are not counted).  The episode running
        when the step budget is spent is cut there (it bootstraps, as at a time limit) and
        closed.  One BLAS thread while learning.  Returns self.

        callback: callback(learner, info: EpisodeInfo) after every training episode
        (returning False stops), or a Stable-Baselines3 callback (``BaseCallback``, e.g.
        ``EvalCallback(eval_env, callback_on_new_best=StopTrainingOnRewardThreshold(475))``,
        or a list of them), driven as SB3's algorithms drive it: ``on_step`` after every
        training step (False stops at once), ``on_rollout_start/end`` around every episode.
        progress_bar: a tqdm bar on stderr.

        Built-in evaluation (SB3's EvalCallback + StopTrainingOnRewardThreshold, without
        SB3): with `eval_env` (an environment of the same spaces), at the end of the first
        training episode after every `eval_freq` training steps, `n_eval_episodes` greedy
        episodes on it (learning nothing; its first reset is seeded with seed + 10,000),
        appended to `self.evaluations` ({"timesteps", "episode", "mean_reward",
        "std_reward", "mean_length"}).  The best mean so far is `self.best_mean_reward`;
        its learned state is kept (in memory, and written to
        `best_model_save_path`/best_model.npz when given, like EvalCallback).
        stop_at_reward: stop once an evaluation's mean reaches it.  restore_best: end
        learn() holding the best evaluated state instead of the last one.  Evaluating
        uses no random numbers: training is the same with or without it.
        """
        for name, v in (("total_timesteps", total_timesteps), ("episodes", episodes)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer))
                                  or v < 1):
                raise ValueError(f"learn: {name} must be a positive integer, got {v!r}")
        if total_timesteps is None and episodes is None:
            raise ValueError("learn: give total_timesteps or episodes")
        evaluator = None
        if eval_env is not None:
            evaluator = _Evaluator(self, eval_env, eval_freq, n_eval_episodes,
                                   best_model_save_path)
        elif stop_at_reward is not None or restore_best or best_model_save_path is not None:
            raise ValueError("learn: stop_at_reward, restore_best and best_model_save_path "
                             "need an eval_env")
        sb3 = _sb3_callback(callback)
        if sb3 is not None:
            callback = None
            sb3.init_callback(self)
        bar = None
        if progress_bar:
            import sys

            from tqdm import tqdm

            bar = tqdm(total=total_timesteps if total_timesteps is not None else episodes,
                       unit="step" if total_timesteps is not None else "ep",
                       desc=type(self).__name__, file=sys.stderr, dynamic_ncols=True)
        steps = done = 0
        stop = [False]
        on_step = None
        if sb3 is not None:
            def on_step():
                if sb3.on_step() is False:
                    stop[0] = True
                    return False
                return True
        try:
            with one_blas_thread():
                if sb3 is not None:
                    sb3.on_training_start(locals(), globals())
                while True:
                    left = None if total_timesteps is None else int(total_timesteps) - steps
                    if sb3 is not None:
                        sb3.on_rollout_start()
                    info = self.run_episode(max_steps=left, on_step=on_step)
                    if sb3 is not None:
                        sb3.on_rollout_end()
                    steps += info.train.steps
                    done += 1
                    if bar is not None:
                        bar.update(info.train.steps if total_timesteps is not None else 1)
                        bar.set_postfix(ep=info.episode, ret=f"{info.train.reward:.1f}")
                    if callback is not None and callback(self, info) is False:
                        break
                    if stop[0]:
                        break
                    if evaluator is not None and evaluator.due(steps):
                        mean = evaluator.evaluate(info.episode)
                        if stop_at_reward is not None and mean >= stop_at_reward:
                            break
                    if (total_timesteps is not None and steps >= total_timesteps) or \
                            (episodes is not None and done >= episodes):
                        break
                if sb3 is not None:
                    sb3.on_training_end()
        finally:
            if bar is not None:
                bar.close()
        if restore_best and evaluator is not None and evaluator.best_tree is not None:
            self._restore(evaluator.best_tree)
        return self

    # -- what SB3's callbacks ask of a model ---------------------------------------------

    @property
    def logger(self):
        """An SB3 Logger (no output), made on first use: SB3 callbacks record to it."""
        if getattr(self, "_logger", None) is None:
            from stable_baselines3.common.utils import configure_logger

            self._logger = configure_logger(verbose=0)
        return self._logger

    def get_vec_normalize_env(self):
        return None  # no VecNormalize: the learner scales its own inputs

    def _restore(self, tree: dict) -> None:
        """Take a learned state of this learner's own `_tree()` (the best evaluated one)."""
        self.agent.set_state(tree["agent"])
        if self.scaler is not None:
            self.scaler.set_state(tree["inputs"])
        self.num_timesteps = int(tree["num_timesteps"])

    # -- acting ----------------------------------------------------------------------------

    def _rows(self, observation):
        """(batched?, list of single observations), checked against the spaces."""
        spec = self.spec
        if spec.robot_dm_env:
            try:
                r = np.asarray(observation["ranges"], np.float64)
                g = np.asarray(observation["goal"], np.float64)
            except (TypeError, KeyError, IndexError, ValueError):
                raise LearnerError("predict: expected the task's observation (a dict with "
                                   "'ranges' and 'goal')") from None
            n = spec.n_beams
            if not (np.all(np.isfinite(r)) and np.all(np.isfinite(g))):
                raise LearnerError("predict: the observation holds NaN or infinite values")
            if r.shape == (n,) and g.shape == (3,):
                return False, [{"ranges": r, "goal": g}]
            if r.ndim == 2 and r.shape[1:] == (n,) and g.shape == (len(r), 3):
                return True, [{"ranges": r[i], "goal": g[i]} for i in range(len(r))]
            raise LearnerError(f"predict: 'ranges' of shape {r.shape} and 'goal' of shape "
                               f"{g.shape} do not fit {n} beams")
        shape = (spec.n_beams + 3,) if spec.is_robot else tuple(spec.shape)
        if np.iscomplexobj(observation):
            raise LearnerError("predict: the observation is complex; expected real numbers")
        try:
            x = np.asarray(observation, np.float64)
        except (TypeError, ValueError):
            raise LearnerError(f"predict: expected an array of shape {shape}") from None
        if not np.all(np.isfinite(x)):
            raise LearnerError("predict: the observation holds NaN or infinite values")
        if x.shape == shape:
            return False, [x]
        if x.ndim == len(shape) + 1 and x.shape[1:] == shape:
            return True, list(x)
        raise LearnerError(f"predict: expected an observation of shape {shape} or a batch "
                           f"(n, {', '.join(map(str, shape))}), got shape {x.shape}")

    def _act(self, obs, deterministic: bool) -> int:
        agent = self.agent
        if not deterministic and self._explore_rng.random() < agent.epsilon:
            return int(self._explore_rng.integers(agent.n_actions))
        return agent.act(obs, greedy=True)

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """(action, state) for an observation or a batch of them, as SB3's predict (so
        stable_baselines3.common.evaluation.evaluate_policy works).  deterministic: the
        greedy action; otherwise epsilon-greedy at the current exploration rate, drawn
        from a generator of its own (training stays reproducible).  The input statistics
        are not updated.  Actions: indices for a Gymnasium env, the wheel speeds to pass
        to env.step for the robot's dm_env.  state is returned as given (no recurrence)."""
        batch, rows = self._rows(observation)
        idx = [self._act(o, deterministic) for o in rows]
        command = self.agent.actions.command
        if self.spec.robot_dm_env:
            out = np.array([command(i) for i in idx], np.float64).reshape(len(idx), -1)
        else:
            out = np.array([command(i) for i in idx], np.int64)
        return (out if batch else out[0]), state

    def q_values(self, observation) -> np.ndarray:
        """The agent's Q values of every action (one observation, or a batch: (n, actions))."""
        batch, rows = self._rows(observation)
        q = np.array([np.asarray(self.agent.q_values(o), np.float64) for o in rows])
        return q if batch else q[0]

    # -- saving ----------------------------------------------------------------------------

    def _tree(self) -> dict:
        return {"format": LEARNER_FORMAT, "version": LEARNER_VERSION,
                "learner": type(self).__name__, "algo": self.algo, "seed": self.seed,
                "greedy_eval": self.greedy_eval, "hyper": dict(self.hyper),
                "env": self.spec.to_tree(), "agent": self.agent.get_state(),
                "inputs": None if self.scaler is None else self.scaler.get_state(),
                "num_timesteps": int(self.num_timesteps)}

    def save(self, path) -> Path:
        """Write the learner to `path` (".npz" added if missing; SB3's ".zip", as its
        callbacks write, becomes ".npz"): one statefile (arrays and a JSON structure, no
        pickle), written atomically.  Returns the path written."""
        from ..statefile import save

        p = Path(path)
        if p.suffix == ".zip":
            p = p.with_suffix(".npz")
        elif p.suffix != ".npz":
            p = p.with_name(p.name + ".npz")
        save(p, self._tree())
        return p

    @classmethod
    def load(cls, path, env=None, **hyper):
        """A learner saved by `save` (or the agent of a `qoselm-mj train` run's
        checkpoint.npz), with `env` to learn or evaluate on (optional: predict needs none).
        hyper: settings to change (not those that fix the learned state's shape).  Refused
        with one LearnerError line: a file of another learner, another environment's
        spaces, changed structural settings, a state that does not fit."""
        from ..statefile import StateFileError, load

        p = Path(path)
        if not p.exists() and p.suffix != ".npz" and p.with_name(p.name + ".npz").exists():
            p = p.with_name(p.name + ".npz")
        try:
            tree = load(p)
        except StateFileError as e:
            raise LearnerError(str(e)) from None
        if not isinstance(tree, dict):
            raise LearnerError(f"{p}: not a saved learner")
        if tree.get("format") == LEARNER_FORMAT:
            who, algo = tree.get("learner"), tree.get("algo")
            try:
                spec, seed, saved = saved_spec(tree["env"]), int(tree["seed"]), tree["hyper"]
                greedy_eval = bool(tree["greedy_eval"])
            except (KeyError, TypeError, ValueError) as e:
                raise LearnerError(f"{p}: damaged learner file ({e})") from None
        elif {"agent", "config", "rows"} <= set(tree) and isinstance(tree["config"], dict):
            c = tree["config"]  # a run's checkpoint.npz: the robot task's dm_env
            algo, who = c.get("algo"), "run checkpoint"
            e = c.get("env") if isinstance(c.get("env"), dict) else {}
            spec = EnvSpec.robot("dm_env", e.get("n_beams"), e.get("fov"), e.get("cutoff"))
            seed, saved = c.get("seed"), c.get("agent")
            greedy_eval = True
        else:
            raise LearnerError(f"{p}: not a saved learner (no {LEARNER_FORMAT} structure)")
        if algo != cls.algo:
            other = next((k.__name__ for k in LEARNERS.values() if k.algo == algo), None)
            raise LearnerError(f"{p}: holds a {algo!r} learner ({who}), not {cls.__name__}'s "
                               f"{cls.algo!r}" + (f"; use {other}.load" if other else ""))
        if not isinstance(saved, dict):
            raise LearnerError(f"{p}: damaged learner file (its settings are not a table)")
        if env is not None:  # the environment's spec (a robot learner fits either face)
            other = env_spec(env)
            if not same_spec(spec, other, any_face=True):
                raise LearnerError(f"{p}: learned on {describe(spec)}; this environment has "
                                   f"{describe(other)}")
            spec = other
        changed = [k for k in STRUCTURAL_AGENT if k in hyper and hyper[k] != saved.get(k)]
        if changed:
            k = changed[0]
            raise LearnerError(f"{p}: saved with {k} = {saved.get(k)!r}; {k} = {hyper[k]!r} "
                               f"does not fit its learned state")
        try:
            cfg = cls._resolve(spec, seed, hyper, base=saved)
        except (ConfigError, TypeError, KeyError) as e:
            raise LearnerError(f"{p}: its settings are refused: {e}") from None
        learner = cls._make(spec, cfg["seed"], cfg["agent"], greedy_eval, env)
        try:
            learner.agent.set_state(tree["agent"])
            if learner.scaler is not None:
                learner.scaler.set_state(tree.get("inputs"))
        except (ValueError, TypeError, KeyError, IndexError, AttributeError) as e:
            raise LearnerError(f"{p}: its learned state does not fit its settings: "
                               f"{' '.join(str(e).split())[:240]}") from None
        if hyper:
            learner.agent.apply_config(cfg["agent"])
        learner.num_timesteps = int(tree.get("num_timesteps", 0) or 0)
        return learner



class QOSELM(Learner):
    """Q-learning with an online-sequential ELM (paper sec. 2.5; agents.q_oselm)."""

    algo = "q-oselm"


class PSOELM(Learner):
    """Q-OSELM's learner with a particle-swarm-chosen hidden layer (sec. 3 / 2.6;
    agents.pso_elm)."""

    algo = "pso-elm"


class PSOELMBatch(Learner):
    """The batch reading of PSO-ELM: a swarm-optimised batch ELM refitted each episode."""

    algo = "pso-elm-batch"


class QOSELMLOO(Learner):
    """Beyond the paper: Q-OSELM on a large hidden layer whose ridge term is chosen by
    closed-form leave-one-out error (PRESS) at every refit (agents.q_loo)."""

    algo = "q-oselm-loo"


class QOSELMEnsemble(Learner):
    """Beyond the paper: an ensemble of Q-OSELMs on different random hidden layers, each
    training episode following one member (agents.q_ensemble)."""

    algo = "q-oselm-ensemble"


class TabularTD(Learner):
    """Tabular Q / TD learning, the paper's baseline (eq. 1; agents.td)."""

    algo = "td"


LEARNERS = {c.algo: c for c in (QOSELM, PSOELM, PSOELMBatch, TabularTD, QOSELMLOO,
                                QOSELMEnsemble)}


def from_config(cfg: dict, env=None, agent=None) -> Learner:
    """The learner of a resolved run configuration (qoselm-mj train) on the robot's dm_env
    `env`; `agent`: an agent already built from it (e.g. restored from a checkpoint)."""
    e = cfg["env"]
    spec = EnvSpec.robot("dm_env", e["n_beams"], e["fov"], e["cutoff"])
    cls = LEARNERS[cfg["algo"]]
    learner = cls._make(spec, cfg["seed"], cfg["agent"], cfg["train"]["greedy_eval"],
                        agent=agent)
    if env is not None:
        learner.env, learner._adapter = env, RobotDmEnv(env)  # the task it was configured for
    return learner


__all__ = ["BOX_DEFAULTS", "BOX_SETTINGS", "Episode", "EpisodeInfo", "Learner", "LearnerError",
           "PSOELM", "PSOELMBatch", "QOSELM", "QOSELMEnsemble", "QOSELMLOO", "TabularTD",
           "from_config", "play_episode"]
