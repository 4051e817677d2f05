"""A peer of ``esorl compare``: model-free deep RL trained on the same plant (issue 14, 3b).

What a user would pick instead of esorl without a model: an off-the-shelf deep-RL agent trained
on samples of the plant. The agent is `rejax <https://github.com/keraJLi/rejax>`_'s TD3 (default),
SAC or PPO, used through rejax's public API only (``rejax.get_algo(name).create(env=...,
env_params=...)``, ``train``, ``make_act``); the optional extra ``esorl[rl]`` installs rejax and
gymnax. It trains on :class:`esorl._studies.gymnax_env.PlantGymnaxEnv`, the experiment's true
plant (eq. (1)) with its disturbance, compiled: the whole training (transitions and updates) is one
XLA program.

Training: ``samples`` transitions of the plant at the control period ``sample_time`` (u held),
episodes of ``episode_time`` (default the experiment's horizon) from x(0) drawn uniformly in the
set X (``x0="box"``, default) or from the experiment's x(0) (``x0="fixed"``), the reward of the
Gymnasium environment (-∫ Q + R u² dt, the termination penalty when x leaves X), the full state x
observed (``observe``; the module notes of :mod:`esorl._studies.gymnax_env` say why y alone
cannot work for a memoryless policy). The wall time of training is measured after compiling
(``compile_s`` apart), with rejax's periodic evaluation switched off.

Evaluation: the learned policy (TD3: deterministic; SAC and PPO: rejax's ``make_act`` samples its
stochastic policy, with a fixed key) closes the loop on the experiment's plant from the
experiment's x(0) over t_final, sampled at ``sample_time`` with u held, the plant integrated by
diffrax (Tsit5, adaptive) with the comparison's three costs
(:class:`esorl._studies.peers_mpc.HeldLoop`): the row's J (∫ Q + R u² of the applied u), the
ultimate bound and the other columns are those of every row of ``esorl compare``
(:func:`esorl._studies.compare.metrics`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from esorl._base import validate as V
from esorl._base.errors import ConfigError
from esorl._base.options import check_ratio, check_seed, check_whole
from esorl._config.experiment import Experiment
from esorl._loops.plants import PlantVariant
from esorl._loops.result import loop_series
from esorl._loops.types import LoopState
from esorl._studies.peers_mpc import HeldLoop, _hold

LABEL = "deep RL (rejax, model-free)"
#: rejax's algorithms this peer runs (continuous actions).
ALGORITHMS = ("td3", "sac", "ppo")
#: The starts of the training episodes.
STARTS = ("box", "fixed")


#: At most this many plant transitions of training (rejax's total_timesteps).
MAX_SAMPLES = 100_000_000
#: At most this many samples in a training episode or in the evaluation run (one held u each).
MAX_RUN_STEPS = 1_000_000
#: At most this many RK4 steps per sample in the training environment.
MAX_SUBSTEPS = 1000
#: How often a training reports its progress (:func:`train`'s ``progress``).
PROGRESS_REPORTS = 50
#: The default budget of plant transitions. Chosen from the measured cost of TD3 with
#: :data:`TD3_DEFAULTS` on Example 1 (``python benchmarks/bench_rl_peer.py``, docs/comparison.md):
#: 7.5-9.6 ms of wall per transition on the shared 2-core VM, plus 20-40 s of compiling and 20 s
#: of evaluation, so 10^4 transitions take 2-2.5 min there; 6·10^4 (about 8 min) gave the best
#: J measured (40.8, against 15.45 for esorl), 10^5 no better.
DEFAULT_SAMPLES = 10_000
#: rejax TD3 settings used unless ``hyper`` names them: 8 environments stepped together, 2
#: updates per iteration (rejax's defaults: 1 and 1, which cost 11.5 ms per transition here and
#: learned less from 10^4: J 82 against 38).
TD3_DEFAULTS: dict[str, Any] = {"num_envs": 8, "num_epochs": 2}


@dataclass(frozen=True)
class RlOptions:
    """Settings of the deep-RL peer.

    Parameters
    ----------
    algorithm : {"td3", "sac", "ppo"}
        rejax's algorithm (default TD3: its policy is deterministic).
    samples : int
        Budget of plant transitions for training (rejax's ``total_timesteps``); default
        :data:`DEFAULT_SAMPLES` (about 2-2.5 min on a 2-core machine, compile included).
    seed : int
        Seed of the training (and of the stochastic policies' evaluation).
    sample_time : float
        Control period h (s): the environment's step and the hold of u.
    episode_time : float, optional
        Length of a training episode (s); default the experiment's t_final.
    x0 : {"box", "fixed"}
        Training episodes start uniformly in the set X, or at the experiment's x(0).
    observe : str
        The observation (parts of ``"y"``, ``"x"``, ``"z"``, ``"t"``), default the state x.
    substeps : int
        RK4 steps per sample in the training environment.
    hyper : dict
        Further keywords of rejax's ``create`` (e.g. ``learning_rate``, ``gamma``,
        ``batch_size``, ``fill_buffer``, ``num_envs``); TD3 takes :data:`TD3_DEFAULTS` for those
        not given; the off-policy algorithms fill their buffer
        with min(2048, samples / 10) transitions unless ``fill_buffer`` is given, and keep
        min(131072, samples) transitions (``buffer_size``: on CPU, rejax's default 131072 made a
        3000-sample training several times slower than a 3000-transition buffer).
    rtol, atol : float
        Tolerances of the evaluation's plant integration.
    """

    algorithm: str = "td3"
    samples: int = DEFAULT_SAMPLES
    seed: int = 0
    sample_time: float = 0.02
    episode_time: float | None = None
    x0: str = "box"
    observe: str = "x"
    substeps: int = 4
    hyper: dict[str, Any] = field(default_factory=dict)
    rtol: float = 1e-8
    atol: float = 1e-10

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise V.fail("rl.algorithm", self.algorithm, "one of " + ", ".join(ALGORITHMS))
        check_whole("rl.samples", self.samples, high=MAX_SAMPLES)
        check_seed("rl.seed", self.seed)
        V.positive("rl.sample_time", self.sample_time)
        if self.episode_time is not None:
            V.positive("rl.episode_time", self.episode_time)
            if self.episode_time < self.sample_time:
                raise V.fail("rl.episode_time", self.episode_time, f">= {self.sample_time}")
        if self.x0 not in STARTS:
            raise V.fail("rl.x0", self.x0, "'box' or 'fixed'")
        check_whole("rl.substeps", self.substeps, high=MAX_SUBSTEPS)
        if not isinstance(self.hyper, dict) or not all(isinstance(k, str) for k in self.hyper):
            raise V.fail("rl.hyper", self.hyper, "a dict of rejax keyword arguments")
        V.positive("rl.rtol", self.rtol)
        V.positive("rl.atol", self.atol)

    def check_run(self, t_final: float) -> None:
        """Raise a ConfigError when a training episode (``episode_time``, default ``t_final``) or
        the evaluation run of ``t_final`` seconds has more than :data:`MAX_RUN_STEPS` samples."""
        episode = ("episode_time", self.episode_time) if self.episode_time else ("t_final", t_final)
        check_ratio(
            episode[1], self.sample_time, MAX_RUN_STEPS, "rl.sample_time",
            "samples in a training episode", horizon=episode[0],
        )  # fmt: skip
        check_ratio(
            t_final, self.sample_time, MAX_RUN_STEPS, "rl.sample_time", "samples in the run"
        )


@dataclass
class RlRun:
    """One closed-loop run of the learned policy: status and series (those of the comparison)."""

    status: str
    series: dict[str, np.ndarray]


@dataclass
class RlAgent:
    """A trained agent: the policy and what its training used.

    Attributes
    ----------
    act : callable
        ``act(obs, key) -> a`` (rejax's ``make_act``), a ∈ [-1, 1].
    env : PlantGymnaxEnv
        The training environment (its ``observation`` turns a plant state into ``obs``).
    params : EnvParams
        The environment's parameters (u_max, dt, ...).
    samples : int
        Transitions used (rejax's ``global_step`` at the end).
    train_s, compile_s : float
        Wall time of the training, and of compiling it (s).
    options : RlOptions
        The settings.
    """

    act: Callable[[Any, Any], Any]
    env: Any
    params: Any
    samples: int
    train_s: float
    compile_s: float
    options: RlOptions


def _import_rejax() -> Any:
    try:
        import rejax
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ConfigError("peers: 'rl' needs rejax and gymnax (pip install 'esorl[rl]')") from err
    return rejax


def _no_evaluation(algo: Any, ts: Any, rng: Any) -> tuple[()]:
    """rejax's evaluation callback, switched off (the peer evaluates on the plant itself)."""
    return ()


def make_env(exp: Experiment, o: RlOptions) -> Any:
    """The training environment of the experiment (see the module notes)."""
    from esorl._studies.gymnax_env import PlantGymnaxEnv

    T = float(exp.t_final if o.episode_time is None else o.episode_time)
    kw: dict[str, Any] = {"dt": o.sample_time, "max_steps": max(1, round(T / o.sample_time))}
    if o.x0 == "box":
        kw["x0_box"] = exp.set_box
    return PlantGymnaxEnv.from_experiment(exp, observe=o.observe, substeps=o.substeps, **kw)


def _steps_per_iteration(algo: Any, algorithm: str) -> int:
    """Plant transitions per training iteration of rejax's algorithm (its ``train`` loop)."""
    n = int(algo.num_envs)
    if algorithm == "td3":
        return n * int(algo.policy_delay)
    if algorithm == "ppo":
        return n * int(algo.num_steps)
    return n  # SAC (rejax's off-policy loop)


def progress_chunk(iterations: int, target: int = PROGRESS_REPORTS) -> int:
    """The divisor m of ``iterations`` that splits them into the number of chunks nearest to
    ``target``: reporting after every m iterations leaves the training's iterations (and so its
    numbers) exactly those of one uninterrupted loop."""
    divisors = [d for d in range(1, iterations + 1) if iterations % d == 0]
    return min(divisors, key=lambda d: (abs(iterations // d - target), d))


def _reporting(algo: Any, o: RlOptions, progress: Callable[[int, int], None]) -> Any:
    """``algo`` calling ``progress(samples done, samples in all)`` from inside the compiled
    training, after every :func:`progress_chunk` iterations (rejax's evaluation callback, run
    through ``jax.debug.callback``; the iterations are the same as without it)."""
    spt = _steps_per_iteration(algo, o.algorithm)
    iterations = -(-int(o.samples) // spt)
    total = iterations * spt

    def report(step: Any) -> None:
        progress(int(step), total)

    def callback(algo: Any, ts: Any, rng: Any) -> tuple[()]:
        jax.debug.callback(report, ts.global_step)
        return ()

    return algo.replace(eval_freq=progress_chunk(iterations) * spt, eval_callback=callback)


def train(
    exp: Experiment,
    opts: RlOptions | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> RlAgent:
    """Train rejax's agent on the experiment's plant with the budget of ``opts``.

    ``progress(done, total)``, if given, is called with the plant transitions done about
    :data:`PROGRESS_REPORTS` times during the training (from the compiled program: the numbers
    are those of a training without it)."""
    o = opts or RlOptions()
    o.check_run(float(exp.t_final))
    rejax = _import_rejax()
    env = make_env(exp, o)
    params = env.default_params
    hyper = dict(o.hyper)
    if o.algorithm == "td3":
        for name, value in TD3_DEFAULTS.items():
            hyper.setdefault(name, value)
    if o.algorithm in ("td3", "sac"):
        hyper.setdefault("fill_buffer", min(2048, max(1, o.samples // 10)))
        hyper.setdefault("buffer_size", min(131_072, int(o.samples)))
    algo_cls = rejax.get_algo(o.algorithm)
    try:
        algo = algo_cls.create(
            env=env, env_params=params, total_timesteps=int(o.samples), eval_freq=int(o.samples),
            skip_initial_evaluation=True, **hyper,
        )  # fmt: skip
    except TypeError as err:
        raise V.fail("rl.hyper", o.hyper, f"keywords of rejax's {o.algorithm} ({err})") from None
    algo = algo.replace(eval_callback=_no_evaluation)
    if progress is not None:
        algo = _reporting(algo, o, progress)
    key = jax.random.PRNGKey(int(o.seed))
    t0 = time.perf_counter()
    compiled = jax.jit(algo.train).lower(key).compile()
    t1 = time.perf_counter()
    ts, _ = compiled(key)
    jax.block_until_ready(ts)
    t2 = time.perf_counter()
    act = jax.jit(algo.make_act(ts))
    return RlAgent(act, env, params, int(ts.global_step), t2 - t1, t1 - t0, o)


@eqx.filter_jit
def _closed_loop(
    plant: PlantVariant, ctrl: Any, env: Any, params: Any, act: Any, y0: LoopState,
    h: Array, T: Array, K: int, key: Array, bound: Array, rtol: float, atol: float,
) -> tuple[LoopState, Array, Array]:  # fmt: skip
    """K samples of the policy's loop in one ``lax.scan``: the states after each sample, the
    applied u of each sample and whether the loop is still sound (solved, finite, bounded)."""

    def one(c: tuple[LoopState, Array], k: Array):
        y, alive = c
        t = k * h
        obs = env.observation(y.x, y.z, t, params)
        a = jnp.reshape(act(obs, jax.random.fold_in(key, k)), (-1,))[0]
        u = params.u_max * jnp.clip(a, -1.0, 1.0)
        good_u = jnp.isfinite(u)
        u = jnp.where(good_u, u, 0.0)
        loop = HeldLoop(plant, ctrl, u, name="rl")
        y1, ok = _hold(loop, y, t, jnp.minimum(h, T - t), rtol, atol)
        sound = ok & good_u & jnp.all(jnp.abs(jnp.concatenate([y1.x, y1.z])) < bound)
        alive1 = alive & sound
        y1 = jax.tree_util.tree_map(lambda new, old: jnp.where(alive1, new, old), y1, y)
        return (y1, alive1), (y1, u, alive1)

    _, (ys, us, alive) = jax.lax.scan(one, (y0, jnp.asarray(True)), jnp.arange(K))
    return ys, us, alive


def run_policy(
    exp: Experiment, agent: RlAgent, *, t_final: float | None = None, kappa: float = 1.0
) -> RlRun:
    """The learned policy's closed loop on the experiment's plant (κ = 1) or its nominal variant.

    From the experiment's x(0), z(0) over ``t_final`` (default the experiment's), u = u_max a
    held over each sample, the plant integrated by diffrax with the comparison's costs; the loop
    is compiled once (one ``lax.scan`` over the samples).
    """
    T = float(exp.t_final if t_final is None else V.positive("t_final", t_final))
    o = agent.options
    o.check_run(T)
    ctrl = exp.controller
    plant = PlantVariant.blended(exp.plant, ctrl.nominal, kappa)
    h = float(o.sample_time)
    K = int(math.ceil(T / h - 1e-9))
    y0 = LoopState(jnp.asarray(exp.x0, dtype=float), jnp.asarray(exp.z0, dtype=float),
                   exp.state0, jnp.zeros(3))  # fmt: skip
    bound = float(exp.options.divergence_bound)
    key = jax.random.PRNGKey(int(o.seed) + 1)
    ys, us, alive = _closed_loop(
        plant, ctrl, agent.env, agent.params, agent.act, y0, jnp.asarray(h), jnp.asarray(T), K,
        key, jnp.asarray(bound), o.rtol, o.atol,
    )  # fmt: skip
    alive_np = np.asarray(alive)
    n_ok = int(np.argmin(alive_np)) if not alive_np.all() else K
    status = "ok" if n_ok == K else f"diverged at t = {n_ok * h:.4g} s"
    first = jax.tree_util.tree_map(lambda a: jnp.expand_dims(a, 0), y0)
    stacked = jax.tree_util.tree_map(lambda a0, a: jnp.concatenate([a0, a[:n_ok]]), first, ys)
    n = n_ok + 1
    u_np = np.asarray(us)
    u_rec = np.concatenate([u_np[: min(n, K)], u_np[min(n, K) - 1 :][:1]])[:n]
    ts = np.minimum(np.arange(n) * h, T)
    loop = HeldLoop(plant, ctrl, jnp.zeros(()), name="rl")
    series = loop_series(loop, ts, stacked, n, us=u_rec)
    return RlRun(status, series)
