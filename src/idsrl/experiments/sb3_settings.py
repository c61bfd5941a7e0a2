"""What of an idsrl config Stable-Baselines3's SAC can match, for
:mod:`idsrl.experiments.sb3_reference`: the checks that refuse a config it cannot match
(another algo, ``seeds``, a seed over 32 bits, a sac preset setting it has no other value for),
the keyword arguments of SB3's SAC that match a config, and the list of where the run still
differs from idsrl's sac (recorded in its config.json)."""

from __future__ import annotations

import dataclasses
from typing import Any

import torch

from idsrl.algo.config import ALGO_PRESETS, Config, resolve
from idsrl.errors import ConfigError

#: SB3 seeds NumPy's global generator with the run seed, which takes only 32 bits.
_MAX_SB3_SEED = 2**32

#: Preset fields whose sac value is the only one SB3's SAC implements (critics_per_member
#: is SB3's n_critics; target_subset must then be all of them, checked apart).
_FIXED = {k: v for k, v in ALGO_PRESETS["sac"].items()
          if k not in ("critics_per_member", "target_subset")}  # fmt: skip


def checked_config(config: Config) -> Config:
    """The resolved config, or a ConfigError naming what SB3's SAC cannot match."""
    if config.algo != "sac":
        raise ConfigError(
            f"the SB3 reference matches idsrl's sac preset only; got algo {config.algo!r} "
            "(use algo='sac')"
        )
    c = resolve(config)
    if c.seeds is not None:
        raise ConfigError("the SB3 reference trains one seed per run: give seed, not seeds")
    if c.seed >= _MAX_SB3_SEED:
        raise ConfigError(f"the SB3 reference needs seed < 2**32 (SB3 seeds NumPy's global "
                          f"generator with it), got {c.seed}")  # fmt: skip
    for name, value in _FIXED.items():
        if getattr(c, name) != value:
            raise ConfigError(f"the SB3 reference cannot match {name}={getattr(c, name)!r}: "
                              f"SB3's SAC has only idsrl's sac value {value!r}")  # fmt: skip
    if c.target_subset != c.critics_per_member:
        raise ConfigError(
            f"the SB3 reference cannot match target_subset={c.target_subset} with "
            f"critics_per_member={c.critics_per_member}: SB3's SAC takes the target's min over "
            "all its critics"
        )
    # SB3 computes in float32: the record says so rather than 'auto'.
    return dataclasses.replace(c, matmul_dtype="float32")


def sac_args(c: Config, device: torch.device) -> dict[str, Any]:
    """The keyword arguments of SB3's SAC that match ``c`` (all but the env)."""
    return dict(
        policy="MlpPolicy", learning_rate=c.actor_lr, buffer_size=c.buffer_size,
        learning_starts=c.learning_starts, batch_size=c.batch_size, tau=c.tau, gamma=c.gamma,
        train_freq=1, gradient_steps=1, target_update_interval=1,
        ent_coef=f"auto_{c.init_alpha!r}",
        target_entropy="auto" if c.target_entropy is None else float(c.target_entropy),
        policy_kwargs={"net_arch": list(c.hidden_sizes), "n_critics": c.critics_per_member},
        seed=c.seed, device=device, verbose=0,
    )  # fmt: skip


def sac_differences(c: Config) -> list[str]:
    """Where this run's SB3 SAC differs from idsrl's sac on the same config (first: the
    learning rates)."""
    lr = (f"SB3 uses one learning rate, actor_lr={c.actor_lr!r}, for the actor, the critics and "
          "the temperature")  # fmt: skip
    if c.critic_lr != c.actor_lr or c.alpha_lr != c.actor_lr:
        lr += f"; critic_lr={c.critic_lr!r} and alpha_lr={c.alpha_lr!r} are not used"
    return [
        lr,
        "SB3's first gradient step follows env step learning_starts + 1, idsrl's env step "
        "learning_starts: one update fewer",
        "SB3's critic loss is 0.5 * the sum of the critics' MSEs, idsrl's the sum (the same "
        "Adam step but for eps); the critic_loss column is doubled to idsrl's scale",
        "SB3's squashed log-prob adds 1e-6 inside the log of the tanh Jacobian",
        "SB3 steps the temperature before the critic, idsrl after the actor (both with the "
        "temperature from before the step)",
        "the random draws (initial weights, replay minibatches, exploration noise) differ",
        "SB3 computes in float32 (matmul_dtype), without torch.compile (compile); no "
        "TensorBoard events (tensorboard) and no checkpoints (checkpoint_every): an "
        "interrupted run starts over",
        "alpha is the temperature at the row; target_var, q_mean, q_std and the policy "
        "diagnostics are not computed (NaN)",
    ]
