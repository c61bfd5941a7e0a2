"""The fields of :class:`idsrl.algo.config.Config`, in groups.

* :class:`TaskConfig`: the task learned (env, reward shaping, success threshold);
* :class:`RunConfig`: what else fixes a run's numbers (seeds, evaluation, precision);
* :class:`PresetConfig` and :class:`AlgoConfig`: the algorithm, its ``algo`` preset and
  hyper-parameters (a ``None`` field takes the preset's value);
* :class:`SessionConfig`: how and where this process trains the run (length, output,
  device, threads, progress): the only fields a resumed run may change
  (:data:`idsrl.algo.config.RESUMABLE_FIELDS`).

Every field is a CLI flag of ``idsrl train``; its docstring is the help.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import tyro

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


@dataclass
class TaskConfig:
    """The task a run learns."""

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


@dataclass
class RunConfig:
    """What fixes a run's numbers besides its task and algorithm."""

    seed: int = 0
    """Seed of every random number generator (networks, replay sampling, env, exploration)."""
    seeds: tuple[int, ...] | None = None
    """Train these seeds side by side in one process, one batched learner (e.g. --seeds 0 1
    2 3): each is the run of its seed in OUT/seed<k>/, as a lone run's directory; replaces
    --seed."""
    eval_every: int = 10_000
    """Evaluate the greedy policy every this many environment steps."""
    eval_episodes: int = 10
    """Episodes per evaluation."""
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


@dataclass
class SessionConfig:
    """How and where this process trains the run; a resumed run may change these."""

    steps: int = 100_000
    """Environment steps to train for (in total, counting a resumed run's earlier steps)."""
    out: Path | None = None
    """Run directory (metrics.csv, TensorBoard events, config.json, checkpoints)."""
    device: str = "auto"
    """'auto' (CUDA when available, else CPU), 'cpu', 'cuda' or 'cuda:N'."""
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


@dataclass
class PresetConfig:
    """The algorithm's preset (first among the fields, as on the command line)."""

    algo: Algo = "ids"
    """Algorithm preset: ids, ids-fixed, sac, sac-pink, redq or sunrise (SPEC §5; sac-pink is
    sac with pink action noise, the correlated-noise control of the exploration study)."""


@dataclass
class AlgoConfig:
    """The algorithm's hyper-parameters (SPEC §1-§5); a ``None`` field takes the preset's
    value."""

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
    'own': min over a random subset of the member's own critics (SAC twin-min, REDQ, SUNRISE).
    A remedy of issue 25 for ids: 'own' with target_subset 1 and bootstrap_prob 0.5 keeps
    the members apart on MountainCarContinuous-v0 (the information term then decides half
    the picks or more) and solved 2 of 5 seeds in 50K steps (seeds 1 and 2, first at 12.5K
    and 15K; today's ids: 0 of 5, one-sided Fisher p = 0.22; docs/results/exploration/).
    On dense Hopper-v5 (the rule's second half, 50K) its critics run away: with one critic
    per member its own target takes no min over critics: q_mean 3522 and 2464 at 50K (seeds
    0 and 1) against today's ids's 249 and 187, critic loss 9.3e4 and 5.7e4 against 308 and
    389, though its returns were not below ids's (final 977 and 982 against 781 and 596):
    6-8x the largest value the stored rewards allow (metrics.csv's value_bound, max r / (1 -
    gamma): 434 and 416), where ids's stay under it. So the ids preset keeps 'ensemble';
    'own' with critics_per_member 2 and target_subset 2 (a twin-min per member, SUNRISE's
    target, whose Hopper critics level off in the study; the exploration preset's arm
    ids-apart-twin) is the fix under test: on MountainCarContinuous-v0 it solved 1 of 5
    seeds in 50K steps (seed 3, first at 17.5K, cand_sigma 0.63 at 10K against 0.03-0.07);
    the other four kept about members apart's unsolved seeds' sigma (0.035-0.074 at 7.5K,
    0.004-0.007 at 50K). One more seed than ids (one-sided Fisher p = 0.5) sent it to the
    rule's dense Hopper-v5 half (3 seeds, 50K), where the twin-min held the critics (final
    q_mean 349, 185 and 205 against ids's 249, 187 and 248, under the value bound) but its
    mean final return, 580 against 691, is more than the rule's 10% below (interval of the
    difference -414 to +318; mean over evaluations 440 against 388): by the rule it stays
    an option and the ids preset keeps 'ensemble', the paper's."""
    target_subset: int | None = None
    """|M|, the size of the random subset the target takes the min over. Preset: 2."""
    entropy_term: Literal["member", "own"] = "member"
    """'member': alpha_j log pi_j(a'|s') of the subset member j (the paper); 'own': of member i."""
    backup_temperature: float | None = None
    """SUNRISE's weighted Bellman backup w = sigmoid(-std*T)+0.5; 0 turns it off. Preset: 20."""
    backup_optimism: float = 0.0
    """beta_b of an optimistic backup: every critic's target adds gamma * beta_b * sigma(s'),
    sigma the std (eq. 3's, 1/E) of every target critic of the ensemble at the next state
    and the members' mean next action (one extra target evaluation of E critics per critic
    update). The ensemble's disagreement varies with the state more than with the action
    (docs/results/exploration-probes/), so IDS's per-step information term cannot tell the
    actions of a state apart; carried by the backup, the disagreement of the states an
    action leads to reaches that action's value, and with it the regret term. Needs E >= 2
    critics. 0: off (the default, the paper's target). A remedy of issue 25; probed at 10 over
    ids-apart-twin on MountainCarContinuous-v0 seed 0 (docs/results/exploration-probes/):
    its training reached the flag by 10K where the arm without it never did, then sigma and
    the bonus fed each other until the critics diverged (q_mean 6.7e5 at 15K)."""
    backup_optimism_cap: float = 0.0
    """The largest bonus beta_b * sigma(s') one target takes (before gamma); 0: no cap. With
    a cap b the bonus cannot feed on the critics' disagreement without end: every value stays
    under (max r + gamma * b) / (1 - gamma). Needs backup_optimism > 0. The cap must sit
    well below what ends the task's episodes: from the bonus alone a state is worth up to
    gamma * b / (1 - gamma) where the critics keep disagreeing, and a terminal transition
    (a goal) ends the bonus with the episode. At backup_optimism 10, cap 1 over
    ids-apart-twin on MountainCarContinuous-v0 (the exploration preset's arm, seeds 0-1)
    both seeds solved by 15K, then lost the flag at 27.5K as q_mean rose to that ceiling
    (99; the flag pays 100) and did not find it again by 50K (docs/results/exploration/):
    not a default."""
    critic_prior_scale: float = 0.0
    """beta of randomized prior functions (Osband, Aslanides and Cassirer, NeurIPS 2018): every
    critic k (and its target) computes Q_k = f_k + beta * p_k, with p_k a network of the
    critic's shapes, randomly initialised per critic from the seed's 'critic_prior' stream and
    never trained (no gradient, no optimizer, no Polyak; saved in checkpoints); only f_k
    learns. The prior keeps the members apart where there is no data, so their disagreement
    (IDS's information term) does not vanish. The prior always runs in float32. 0: off (the
    default). A remedy of issue 25, on MountainCarContinuous-v0: under the shared ensemble
    target beta 3 and 10 collapsed like the default (one seed each, 15K); with the members
    apart (bootstrap 0.5, own target) beta 3 kept the critics apart, yet did not solve its
    seed 0 in 50K (docs/results/exploration/)."""

    # --- actor (SPEC §3) ------------------------------------------------------------------
    actor_q: Literal["own", "mean"] | None = None
    """'own': the member's own critics (min over its twins); 'mean': the mean of all critics."""
    actor_optimism: float = 0.0
    """kappa of optimistic actors: member n's actor maximises Q + kappa*sigma at its action,
    Q as actor_q says and sigma the std over every online critic of the ensemble (eq. 3's,
    1/E), so the actors propose the actions the critics disagree on and IDS has candidates
    to direct; the gradient reaches the action through sigma too. It costs every critic at
    every member's actions in the actor update (as actor_q='mean' does). 0: off (the
    default, the paper's actors). A remedy of issue 25: over members apart with priors on
    MountainCarContinuous-v0, kappa 1 (to 12.5K) and 10 (to 10K) left the actors as they
    were without it (docs/results/exploration-probes/)."""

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
    episode (a remedy of issue 25: under 'ids' on MountainCarContinuous-v0, seed 0, it
    collapsed like white candidates, to two digits in every diagnostic up to 20K steps; the
    rule still picks the candidate of least regret, so the executed path is not one pink
    sequence; docs/results/exploration-probes/). The warm-up's uniform actions and the greedy
    evaluation are unchanged. Preset: white; sac-pink pink."""
    candidates_per_actor: int = 1
    """k: actions each actor proposes per step (K = k*N candidates). 1: k = 4 did worse on
    sparse Hopper-v5 at eta 10 (docs/results/sensitivity/)."""
    uniform_candidates: int = 0
    """M: actions drawn uniformly from the action box at every IDS step, added to the K
    candidates of the actors (the rule picks among K + M; the critics judge every one),
    from the seed's 'noise' stream after the actors' draws. The actors only propose near
    their own policies, so once those collapse IDS has nothing far to choose; uniform
    candidates let the information term reach any action. metrics.csv:
    pick_uniform_share. 0: off (the default, the paper's rule). IDS only. A remedy of issue
    25: M = 8 over members apart with priors 3 on MountainCarContinuous-v0 (one seed, 30K
    steps) picked a uniform candidate on at most the share a blind pick would and never
    reached the flag: the critics' disagreement varies with the state, not the action
    (docs/results/exploration-probes/)."""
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
