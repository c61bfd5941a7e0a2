"""Typed configuration. Every field is a CLI flag of ``idsrl train``; its docstring is the help.

Fields whose default is ``None`` take the value of the chosen ``algo``'s preset (see
:data:`ALGO_PRESETS` and the README's table); :func:`resolve` fills them in and validates the
result. The resolved config is what a run saves and what a checkpoint restores.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import tyro

from idsrl.core.typecheck import check_field_types
from idsrl.errors import ConfigError

# A dict given on the command line as one JSON string.
JsonDict = Annotated[
    dict[str, Any],
    tyro.constructors.PrimitiveConstructorSpec(
        nargs=1,
        metavar="JSON",
        instance_from_str=lambda args: _json_object(args[0]),
        is_instance=lambda value: isinstance(value, dict),
        str_from_instance=lambda value: [json.dumps(value)],
    ),
]


def _json_object(text: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"not valid JSON: {exc}") from exc
    if not isinstance(value, dict):
        raise ValueError("expected a JSON object such as '{\"key\": 1}'")
    return value


Algo = Literal["ids", "ids-fixed", "sac", "sac-pink", "redq", "sunrise"]
ALGOS: tuple[str, ...] = ("ids", "ids-fixed", "sac", "sac-pink", "redq", "sunrise")


@dataclass
class Config:
    """Configuration of one training run."""

    # --- run ---------------------------------------------------------------------------
    algo: Algo = "ids"
    """Algorithm preset: ids, ids-fixed, sac, sac-pink, redq or sunrise (SPEC §5; sac-pink is
    sac with pink action noise, the correlated-noise control of the exploration study)."""
    env: str = "Hopper-v5"
    """Gymnasium environment id (Box action space)."""
    env_kwargs: JsonDict = field(default_factory=dict)
    """Keyword arguments passed to gymnasium.make, as JSON on the CLI."""
    sparsity: float | None = None
    """Train on the sparsified task whose shipped threshold zeroes this fraction (e.g. 0.9)."""
    sparse_threshold: float | None = None
    """Sparsify the reward with this threshold tau: r' = r if r >= tau else 0."""
    action_cost: float = 0.0
    """Train on reward - c*||a||_2 each step (a in the env's own action units), the
    hard-exploration setting of MaxInfoRL (Sukhija et al. 2025); 0 leaves the reward alone.
    The return without the cost is logged beside it."""
    success_threshold: float | None = None
    """Evaluation return at or above which a run counts as solved (metrics.csv solved_step,
    idsrl table's 'solved k/n'). None: the shipped value for the env (idsrl.envs.tasks, e.g.
    90 for MountainCarContinuous-v0), or no threshold where none is shipped."""
    steps: int = 100_000
    """Environment steps to train for (in total, counting a resumed run's earlier steps)."""
    seed: int = 0
    """Seed of every random number generator (networks, replay sampling, env, exploration)."""
    seeds: tuple[int, ...] | None = None
    """Train these seeds side by side in one process, one batched learner (e.g. --seeds 0 1
    2 3): each is the run of its seed in OUT/seed<k>/, as a lone run's directory; replaces
    --seed."""
    out: Path | None = None
    """Run directory (metrics.csv, TensorBoard events, config.json, checkpoints)."""
    device: str = "auto"
    """'auto' (CUDA when available, else CPU), 'cpu', 'cuda' or 'cuda:N'."""
    eval_every: int = 10_000
    """Evaluate the greedy policy every this many environment steps."""
    eval_episodes: int = 10
    """Episodes per evaluation."""
    checkpoint_every: int = 0
    """Write a checkpoint every this many steps (0: only at the end of the run)."""
    progress: bool = True
    """Show a progress bar."""
    tensorboard: bool = True
    """Write TensorBoard events beside metrics.csv."""
    compile: bool = False
    """torch.compile the learner's network passes (same results to float tolerance; a
    performance switch, slower on CPU so far, see docs/performance.md)."""
    threads: int = 0
    """torch intra-op CPU threads (torch.set_num_threads) for the run; 0 leaves torch's
    default. On a CPU shared with other jobs, 1 is much faster (docs/performance.md)."""
    matmul_dtype: Literal["auto", "float32", "bfloat16"] = "auto"
    """Precision of the matrix products, where nearly all the FLOPs are. 'bfloat16': products
    of bfloat16-rounded inputs with float32 accumulation, while the weights, their gradients,
    the optimizer, losses and targets stay float32 (on a CPU with AMX or AVX512-BF16 through
    oneDNN's bfloat16 mode for float32 matmuls; on CUDA with bfloat16 copies of the weights
    cast once per optimizer step). 'auto': bfloat16 on CPUs with AMX or AVX512-BF16 and on
    CUDA GPUs of compute capability >= 8.0, float32 elsewhere; config.json records the
    resolved value and a resumed run keeps it. The default since the 50K-step learning check
    of issue 11 (3 seeds per precision, docs/results/bf16/); 'float32' is one flag away.
    Results differ from float32 at bfloat16 rounding (~3 significant digits)."""

    # --- ensemble (SPEC §1) -------------------------------------------------------------
    num_members: int | None = None
    """N, the number of actors (and critic groups). Preset: ids 8, sac 1, redq 1, sunrise 5."""
    critics_per_member: int | None = None
    """Q-networks per member. Preset: ids 1, sac 2, redq 10, sunrise 2."""
    hidden_sizes: tuple[int, ...] = (256, 256)
    """Hidden layer widths of every actor and critic MLP (ReLU)."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actors."""
    critic_lr: float = 3e-4
    """Adam learning rate of the critics."""
    alpha_lr: float = 3e-4
    """Adam learning rate of the log-temperatures."""
    batch_size: int = 256
    """Minibatch size of every update."""
    gamma: float = 0.99
    """Discount factor."""
    tau: float = 0.005
    """Polyak rate of the target critics."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions."""
    learning_starts: int = 5_000
    """Uniform-random environment steps before the first update."""
    init_alpha: float = 1.0
    """Initial temperature of every member."""
    target_entropy: float | None = None
    """Entropy target of the temperature loss (None: -|A|)."""
    bootstrap_prob: float | None = None
    """beta: each transition trains member n with probability beta. Preset: 1.0; sunrise 0.5."""
    loss_normalization: Literal["mean", "sunrise"] | None = None
    """'mean': sum(m*l)/B (SPEC §3); 'sunrise': sum(m*l)/(sum(m)+1). Preset: sunrise for sunrise."""

    # --- critic target (SPEC §3, §5) ------------------------------------------------------
    target_pool: Literal["ensemble", "own"] | None = None
    """'ensemble': min over a random subset of all members' target critics (IDS, SPEC §3);
    'own': min over a random subset of the member's own critics (SAC twin-min, REDQ, SUNRISE)."""
    target_subset: int | None = None
    """|M|, the size of the random subset the target takes the min over. Preset: 2."""
    entropy_term: Literal["member", "own"] = "member"
    """'member': alpha_j log pi_j(a'|s') of the subset member j (the paper); 'own': of member i."""
    backup_temperature: float | None = None
    """SUNRISE's weighted Bellman backup w = sigmoid(-std*T)+0.5; 0 turns it off. Preset: 20."""
    critic_prior_scale: float = 0.0
    """beta of randomized prior functions (Osband, Aslanides and Cassirer, NeurIPS 2018): every
    critic k (and its target) computes Q_k = f_k + beta * p_k, with p_k a network of the
    critic's shapes, randomly initialised per critic from the seed's 'critic_prior' stream and
    never trained (no gradient, no optimizer, no Polyak; saved in checkpoints); only f_k
    learns. The prior keeps the members apart where there is no data, so their disagreement
    (IDS's information term) does not vanish. The prior always runs in float32. 0: off (the
    default); a remedy measured in issue 25."""

    # --- actor (SPEC §3) ------------------------------------------------------------------
    actor_q: Literal["own", "mean"] | None = None
    """'own': the member's own critics (min over its twins); 'mean': the mean of all critics."""

    # --- exploration (SPEC §2, §5) --------------------------------------------------------
    explore: Literal["ids", "ucb", "sample"] | None = None
    """Behaviour rule: 'ids' (eqs. 3-6), 'ucb' (SUNRISE) or 'sample' (a member's policy)."""
    action_noise: Literal["white", "pink"] | None = None
    """Noise of the behaviour actions sampled from the policies: 'white' i.i.d. N(0, 1)
    draws, or 'pink': tanh(mean + std * eps_t) at step t of an episode, eps one Gaussian
    sequence per episode and action dimension with a 1/f power spectrum (beta = 1) and unit
    variance at every step (Eberhard et al., ICLR 2023), as long as the env's time limit
    (1000 steps without one; a longer episode goes on with a fresh one), drawn anew at every
    episode start by idsrl.core.noise (our own FFT generator: Timmer and Koenig's method, as in the
    colorednoise package, exactly normalised) from the seed's 'action_noise' stream, and
    checkpointed with the run. Under explore='sample' the chosen member samples with it;
    under 'ids' and 'ucb' every candidate (each of the k samples of each of the N actors)
    has a sequence of its own, so each candidate follows a correlated path through the
    episode (a remedy of issue 25). The warm-up's uniform actions and the greedy evaluation
    are unchanged. Preset: white; sac-pink pink."""
    candidates_per_actor: int = 1
    """k: actions each actor proposes per step (K = k*N candidates). 1: k = 4 did worse on
    sparse Hopper-v5 at eta 10 (docs/results/sensitivity/)."""
    ids_lambda: float = 0.1
    """lambda of the regret surrogate (eq. 4). 0.1: lambda = 1 made the rule conservative and
    did worse on sparse Hopper-v5 at eta 10 (2 seeds, docs/results/sensitivity/)."""
    ids_eta: float = 10.0
    """eta, the weight of the information gain in the score (eq. 6); 0 is conservative. 10:
    the best of {0, 1, 10, 100} on sparse Hopper-v5 at 50K steps, and no worse than 1 on
    dense Hopper-v5 (2-3 seeds each, docs/results/sensitivity/)."""
    ids_scale: Literal["none", "sigma"] = "none"
    """'none': eq. 6 as in the paper, Delta^2 - eta*log(1+var), in Q units. 'sigma': eq. 6 of
    Q/s, (Delta/s)^2 - eta*log(1+var/s^2), with s a running mean of the candidates' sigma
    (scale-free: lambda and eta mean the same at every return scale; README). 'none': 'sigma'
    did worse at eta 10 on sparse Hopper-v5 (docs/results/sensitivity/)."""
    ids_scale_horizon: int = 1000
    """H of --ids-scale sigma: s is the mean of the first H IDS steps' mean candidate sigma,
    then an exponential moving average with rate 1/H."""
    ids_scale_floor: float = 1e-6
    """Lower bound of s under --ids-scale sigma (Q units), so that it never divides by ~0."""
    ucb_lambda: float = 1.0
    """lambda of SUNRISE's UCB score mean + lambda*std."""
    eval_action: Literal["greedy_q", "mean_action"] | None = None
    """Evaluation action: 'greedy_q' (argmax of mean Q over the members' deterministic actions)
    or 'mean_action' (mean of the members' deterministic actions; SAC/REDQ/SUNRISE)."""

    # --- update-to-data ratio (SPEC §4) ---------------------------------------------------
    utd: Literal["dynamic", "fixed"] | None = None
    """'dynamic' (IDS: critics update while the targets disagree) or 'fixed'."""
    critic_updates: int | None = None
    """G, critic updates per env step under the fixed UTD. Preset: 1; redq 20."""
    max_critic_updates: int = 20
    """Cap on critic updates per env step under the dynamic UTD."""
    utd_variance_scale: float = 1.0
    """c in the stopping probability p = sigmoid(-v/c) + 1/2."""


#: Per-algorithm values of the fields that default to ``None`` (SPEC §5).
ALGO_PRESETS: dict[str, dict[str, Any]] = {
    "ids": dict(
        num_members=8, critics_per_member=1, target_pool="ensemble", target_subset=2,
        actor_q="own", explore="ids", eval_action="greedy_q", utd="dynamic", critic_updates=1,
        bootstrap_prob=1.0, loss_normalization="mean", backup_temperature=0.0,
        action_noise="white",
    ),
    "ids-fixed": dict(
        num_members=8, critics_per_member=1, target_pool="ensemble", target_subset=2,
        actor_q="own", explore="ids", eval_action="greedy_q", utd="fixed", critic_updates=1,
        bootstrap_prob=1.0, loss_normalization="mean", backup_temperature=0.0,
        action_noise="white",
    ),
    "sac": dict(
        num_members=1, critics_per_member=2, target_pool="own", target_subset=2,
        actor_q="own", explore="sample", eval_action="mean_action", utd="fixed",
        critic_updates=1, bootstrap_prob=1.0, loss_normalization="mean", backup_temperature=0.0,
        action_noise="white",
    ),
    "sac-pink": dict(
        num_members=1, critics_per_member=2, target_pool="own", target_subset=2,
        actor_q="own", explore="sample", eval_action="mean_action", utd="fixed",
        critic_updates=1, bootstrap_prob=1.0, loss_normalization="mean", backup_temperature=0.0,
        action_noise="pink",
    ),
    "redq": dict(
        num_members=1, critics_per_member=10, target_pool="own", target_subset=2,
        actor_q="mean", explore="sample", eval_action="mean_action", utd="fixed",
        critic_updates=20, bootstrap_prob=1.0, loss_normalization="mean", backup_temperature=0.0,
        action_noise="white",
    ),
    "sunrise": dict(
        num_members=5, critics_per_member=2, target_pool="own", target_subset=2,
        actor_q="own", explore="ucb", eval_action="mean_action", utd="fixed", critic_updates=1,
        bootstrap_prob=0.5, loss_normalization="sunrise", backup_temperature=20.0,
        action_noise="white",
    ),
}  # fmt: skip


def resolve(config: Config) -> Config:
    """Return a copy with every ``None`` preset field filled from the algo, validated."""
    check_types(config)
    if config.algo not in ALGO_PRESETS:
        raise ConfigError(f"unknown algo {config.algo!r}; choose one of {', '.join(ALGOS)}")
    values = dataclasses.asdict(config)
    for name, value in ALGO_PRESETS[config.algo].items():
        if values[name] is None:
            values[name] = value
    values["hidden_sizes"] = tuple(values["hidden_sizes"])
    if values["seeds"] is not None:
        values["seeds"] = tuple(values["seeds"])
    resolved = Config(**values)
    validate(resolved)
    return resolved


#: Seeds are offset (``10_000 + 1_000 * seed + episode`` for evaluation) and fed to torch,
#: NumPy and Gymnasium; torch's range is the 64-bit integers (NumPy and Gymnasium take any
#: non-negative integer).
MAX_SEED = 2**62


def check_types(config: Config) -> None:
    """Raise :class:`ConfigError` naming the first field whose value has the wrong type.

    A dataclass does not check its field types, and a config can come from a JSON file or
    Python code; a wrong type would otherwise surface later as an unrelated traceback.
    """
    check_field_types(config)


def validate(c: Config) -> None:
    """Raise :class:`ConfigError` naming the first invalid field of a resolved config."""

    def need(ok: bool, message: str) -> None:
        if not ok:
            raise ConfigError(message)

    check_types(c)
    for f in dataclasses.fields(c):
        value = getattr(c, f.name)
        if isinstance(value, float):
            need(math.isfinite(value), f"{f.name} must be finite, got {value}")
    need(0 <= c.seed < MAX_SEED, f"seed must be in [0, 2**62), got {c.seed}")
    if c.seeds is not None:
        need(len(c.seeds) >= 1, "seeds must name at least one seed")
        need(len(set(c.seeds)) == len(c.seeds), f"seeds must be distinct, got {list(c.seeds)}")
        bad = [s for s in c.seeds if not 0 <= s < MAX_SEED]
        need(not bad, f"seeds must be in [0, 2**62), got {bad[0] if bad else ''}")
    need(isinstance(c.env, str) and c.env.strip() != "", "env must be a Gymnasium env id")

    n, per = c.num_members, c.critics_per_member
    assert n is not None and per is not None and c.target_subset is not None
    need(n >= 1, f"num_members (N) must be >= 1, got {n}")
    need(per >= 1, f"critics_per_member must be >= 1, got {per}")
    pool = n * per if c.target_pool == "ensemble" else per
    need(
        1 <= c.target_subset <= pool,
        f"target_subset (|M|) must be in [1, {pool}] for target_pool={c.target_pool!r} "
        f"with N={n} and {per} critic(s) per member, got {c.target_subset}",
    )
    need(c.candidates_per_actor >= 1, f"candidates_per_actor (k) must be >= 1, got "
         f"{c.candidates_per_actor}")  # fmt: skip
    need(c.ids_lambda >= 0, f"ids_lambda must be >= 0, got {c.ids_lambda}")
    need(c.ids_eta >= 0, f"ids_eta must be >= 0, got {c.ids_eta}")
    need(c.ucb_lambda >= 0, f"ucb_lambda must be >= 0, got {c.ucb_lambda}")
    need(c.critic_prior_scale >= 0, f"critic_prior_scale must be >= 0, got "
         f"{c.critic_prior_scale}")  # fmt: skip
    need(c.ids_scale_horizon >= 1, f"ids_scale_horizon must be >= 1, got "
         f"{c.ids_scale_horizon}")  # fmt: skip
    need(c.ids_scale_floor > 0, f"ids_scale_floor must be > 0, got {c.ids_scale_floor}")
    assert c.bootstrap_prob is not None and c.critic_updates is not None
    need(0 < c.bootstrap_prob <= 1, f"bootstrap_prob must be in (0, 1], got {c.bootstrap_prob}")
    need(c.critic_updates >= 1, f"critic_updates (G) must be >= 1, got {c.critic_updates}")
    need(c.max_critic_updates >= 1, f"max_critic_updates must be >= 1, got "
         f"{c.max_critic_updates}")  # fmt: skip
    need(c.utd_variance_scale > 0, f"utd_variance_scale must be > 0, got {c.utd_variance_scale}")
    need(c.steps >= 1, f"steps must be >= 1, got {c.steps}")
    need(c.learning_starts >= 0, f"learning_starts must be >= 0, got {c.learning_starts}")
    need(
        c.steps > c.learning_starts,
        f"steps ({c.steps}) must exceed learning_starts ({c.learning_starts}), "
        "or the run would never update",
    )
    need(c.batch_size >= 1, f"batch_size must be >= 1, got {c.batch_size}")
    need(c.buffer_size >= c.batch_size, f"buffer_size must be >= batch_size, got {c.buffer_size}")
    need(0 <= c.gamma < 1, f"gamma must be in [0, 1), got {c.gamma}")
    need(0 < c.tau <= 1, f"tau must be in (0, 1], got {c.tau}")
    for name in ("actor_lr", "critic_lr", "alpha_lr", "init_alpha"):
        need(getattr(c, name) > 0, f"{name} must be > 0, got {getattr(c, name)}")
    need(all(h >= 1 for h in c.hidden_sizes), f"hidden_sizes must be positive, got "
         f"{c.hidden_sizes}")  # fmt: skip
    need(c.eval_every >= 1, f"eval_every must be >= 1, got {c.eval_every}")
    need(c.eval_episodes >= 1, f"eval_episodes must be >= 1, got {c.eval_episodes}")
    # Seeds' evaluation start states are 1,000 reset seeds apart (evaluation.eval_start_seed).
    need(
        c.eval_episodes <= 1000,
        f"eval_episodes must be <= 1000 (each run seed has 1,000 "
        f"evaluation start states), got {c.eval_episodes}",
    )
    need(c.threads >= 0, f"threads must be >= 0, got {c.threads}")
    need(c.checkpoint_every >= 0, f"checkpoint_every must be >= 0, got {c.checkpoint_every}")
    assert c.backup_temperature is not None
    need(c.backup_temperature >= 0, f"backup_temperature must be >= 0, got "
         f"{c.backup_temperature}")  # fmt: skip
    if c.backup_temperature > 0:
        need(
            c.target_pool == "own" and c.target_subset == per,
            "the weighted Bellman backup (backup_temperature > 0) needs target_pool='own' and "
            "target_subset equal to critics_per_member (the std is over all 2N target values)",
        )
    need(c.action_cost >= 0, f"action_cost must be >= 0, got {c.action_cost}")
    if c.sparsity is not None:
        need(0 < c.sparsity < 1, f"sparsity must be in (0, 1), got {c.sparsity}")
        need(c.sparse_threshold is None, "give either sparsity or sparse_threshold, not both")


def to_json_dict(config: Config) -> dict[str, Any]:
    """A JSON-serialisable dict of the config (paths as strings, tuples as lists)."""
    values = dataclasses.asdict(config)
    values["out"] = None if config.out is None else str(config.out)
    values["hidden_sizes"] = list(config.hidden_sizes)
    return values


def from_json_dict(values: dict[str, Any]) -> Config:
    """Inverse of :func:`to_json_dict`; unknown keys are an error, not silently dropped."""
    known = {f.name for f in dataclasses.fields(Config)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ConfigError(f"unknown config key(s): {', '.join(unknown)}")
    values = dict(values)
    if isinstance(values.get("out"), str):
        values["out"] = Path(values["out"])
    for name in ("hidden_sizes", "seeds"):
        if isinstance(values.get(name), list):
            values[name] = tuple(values[name])
    config = Config(**values)
    check_types(config)
    return config


def load_json(path: Path) -> Config:
    """Read a config file: a JSON object of :class:`Config` fields (any subset; the rest keep
    their defaults), or a run's ``config.json`` (whose ``"config"`` entry is used).

    Unknown keys and values of the wrong type are a :class:`ConfigError` naming the file.
    """
    try:
        values = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"cannot read config file {path}: {exc}") from exc
    if not isinstance(values, dict):
        raise ConfigError(f"config file {path} does not hold a JSON object")
    if isinstance(values.get("config"), dict) and "versions" in values:
        values = values["config"]  # a run directory's config.json record
    try:
        return from_json_dict(values)
    except ConfigError as exc:
        raise ConfigError(f"config file {path}: {exc}") from exc
