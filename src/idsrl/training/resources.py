"""Per-device decisions of a run: which device, how many CPU threads, whether it fits.

Everything here looks at the machine, not at the algorithm: :func:`resolve_device` turns
``Config.device`` into a ``torch.device``, :func:`set_threads` applies ``Config.threads``,
:func:`warn_if_cpu_shared` warns before several torch threads share a busy CPU,
:func:`check_memory` refuses a config whose replay and networks cannot fit
(:func:`estimated_bytes`), and :func:`synchronize` waits for a device's queued work (for
timings). The precision of the products is decided in :mod:`idsrl.core.precision`.
"""

from __future__ import annotations

import itertools
import os
import warnings

import torch

from idsrl.algo.config import Config
from idsrl.errors import ConfigError


def resolve_device(name: str) -> torch.device:
    """``auto`` picks CUDA when available; anything else is passed to ``torch.device``."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError as exc:
        raise ConfigError(f"unknown device {name!r}: {exc}") from exc
    if device.type not in ("cpu", "cuda", "mps"):
        raise ConfigError(f"device {name!r} is not supported; use 'auto', 'cpu' or 'cuda[:N]'")
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device {name!r} asked for, but CUDA is not available here")
    if device.type == "cuda" and (device.index or 0) >= torch.cuda.device_count():
        raise ConfigError(
            f"device {name!r} asked for, but only {torch.cuda.device_count()} CUDA device(s) "
            "are visible"
        )
    return device


def set_threads(config: Config) -> None:
    """Apply ``Config.threads`` (torch's intra-op threads; 0 leaves torch's default)."""
    if config.threads > 0:
        torch.set_num_threads(config.threads)


def synchronize(device: torch.device) -> None:
    """Wait for the work queued on ``device`` (CUDA runs asynchronously; CPU does not)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _mlp_params(sizes: list[int]) -> int:
    return sum(a * b + b for a, b in itertools.pairwise(sizes))


def estimated_bytes(config: Config, obs_dim: int, act_dim: int) -> int:
    """A lower bound on the memory a run allocates up front: the replay storage, the
    networks with their gradients and Adam moments, and one minibatch's activations."""
    c = config
    assert c.num_members is not None and c.critics_per_member is not None
    n, critics, hidden = c.num_members, c.num_members * c.critics_per_member, c.hidden_sizes
    replay = c.buffer_size * (2 * obs_dim + act_dim + 3 + n)
    actor = n * _mlp_params([obs_dim, *hidden, 2 * act_dim])
    critic = critics * _mlp_params([obs_dim + act_dim, *hidden, 1])
    activations = c.batch_size * sum(hidden) * (n + 2 * critics)
    return 4 * (replay + 4 * actor + 5 * critic + activations)


def check_memory(config: Config, obs_dim: int, act_dim: int, device: torch.device) -> None:
    """Refuse (:class:`ConfigError`) a config that needs more memory than ``device`` has."""
    need = estimated_bytes(config, obs_dim, act_dim)
    try:
        if device.type == "cuda":
            total = int(torch.cuda.mem_get_info(device)[1])
        else:
            total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, RuntimeError, AttributeError):
        return  # unknown total: let the allocation decide
    if need > total:
        raise ConfigError(
            f"this config needs at least {need / 2**30:.1f} GiB on {device} (replay buffer of "
            f"{config.buffer_size} transitions, networks {config.hidden_sizes}, batch "
            f"{config.batch_size}), but the device has {total / 2**30:.1f} GiB; lower "
            "--buffer-size, --hidden-sizes or --batch-size"
        )


def runnable_others(path: str = "/proc/loadavg") -> int | None:
    """Threads other than the caller that are runnable now, or None where unknown.

    The fourth field of Linux's ``/proc/loadavg`` is ``runnable/total`` scheduling
    entities at the moment of reading; the reading thread is one of the runnable ones.
    """
    try:
        with open(path) as f:
            runnable = int(f.read().split()[3].split("/")[0])
    except (OSError, IndexError, ValueError):
        return None
    return max(runnable - 1, 0)


class SharedCPUWarning(RuntimeWarning):
    """Other processes keep the CPU busy while torch would use several threads."""


def warn_if_cpu_shared(config: Config, device: torch.device) -> None:
    """Warn when other jobs already load the CPU and torch will use several threads.

    Several torch threads on cores that other processes also use wait at every parallel
    op's barrier for a descheduled thread: on the 2-core VM of docs/performance.md an IDS
    run beside one other run went ~10x slower than alone, and the quick start (2 threads)
    beside one single-threaded run ~13x slower. So it warns when the threads do not fit on
    the cores the others leave free: threads + load > cores + 0.5, with the 1-minute load
    average read before this run adds to it (one other busy process on 2 cores reads ~1).
    The load average lags by minutes (pip leaves ~0.7 behind on an idle machine), so where
    ``/proc/loadavg`` says how many threads are runnable right now it also asks that those
    other than this one plus the threads exceed the cores (:func:`runnable_others`).
    The warning names the caller of the function that calls this one (the caller of
    ``Trainer(...)``).
    """
    if device.type != "cpu" or config.threads > 0 or not hasattr(os, "getloadavg"):
        return
    threads, cores = torch.get_num_threads(), os.cpu_count() or 1
    load = os.getloadavg()[0]
    others = runnable_others()
    busy_now = others is None or others + threads > cores
    if threads > 1 and threads + load > cores + 0.5 and busy_now:
        warnings.warn(
            f"the CPU is already busy (1-minute load {load:.1f} on {cores} cores) and torch "
            f"will use {threads} threads, which then wait on each other and can run many "
            f"times slower; pass --threads 1 (Config.threads) when sharing the machine "
            f"(docs/performance.md)",
            SharedCPUWarning,
            stacklevel=3,
        )
