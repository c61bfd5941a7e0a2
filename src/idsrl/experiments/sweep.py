"""Sweeps: a grid of runs (algorithms x envs x dense/sparse x seeds) on a local process pool
by default, or on a Ray cluster; finished runs are skipped and interrupted ones resumed.

``--preset figure1`` is the paper's Figure 1: ids, ids-fixed, sac and sunrise on Hopper,
Walker2d and Ant, dense and sparse (0.9), four seeds, evaluated every 10K steps.

``--variants`` adds one more axis, named settings of any Config fields (a hyper-parameter
study): each variant's runs go under ``OUT/<variant>/`` in the usual layout, and the task
figure ``OUT/<task>-variants.png`` has one line per (algorithm, variant).
``--preset sensitivity-eta`` is the first stage of the IDS sensitivity study (eta over decades
on sparse Hopper, docs/results/sensitivity/README.md).

``--preset study`` is the learning study of docs/results/study/README.md, in stages run in
order: (1) ids and sac on Hopper-v5 dense and sparse (0.9), with Stable-Baselines3's SAC on
dense Hopper as the external reference of the sac preset (``sb3-sac``,
:mod:`idsrl.experiments.sb3_reference`); (2) sunrise and ids-fixed on the same tasks; (3) ids
and sac on sparse Walker2d-v5; then the rest of the paper's Figure 1: (4) ids, sac and sunrise
on dense Walker2d-v5 and Ant-v5; (5) ids-fixed on both, sunrise on sparse Walker2d; (6) every
algorithm on sparse Ant-v5 (0.9); three seeds, 100K steps. ``--results DIR`` copies every finished
run's config.json and metrics.csv to ``DIR`` (the results tree kept in git) and counts a run
finished there as done, so a study runs in parts over several sittings.

``--preset ablations`` is the paper's claims (d) and (e) on dense Hopper-v5 at 50K steps:
ids with N in {4, 8, 16} members and bootstrap proportion beta in {0.5, 0.8, 1}, one variant
from the preset (N = 8, beta = 1) at a time, three seeds.

``--preset exploration`` is the exploration study of docs/results/exploration/README.md in
stages: ids, sac and sac-pink on MountainCarContinuous-v0 (5 seeds, 50K steps), the remedies
as arms of ids (``--arms``: named algorithms, each a preset and changes to it, whose runs go
under OUT/<task>/<arm>/), ids and those arms on dense Hopper-v5 (3 seeds, 50K steps: what a
remedy costs on a dense task), then the three on the sparse cartpole swing-up with an action
cost (3 seeds, 100K steps; the stage names its task directory), and last the optimistic
backup over the twin-min arm on MountainCarContinuous-v0 (5 seeds, 50K steps).

Runs start seed by seed (every cell's first seed, then every cell's second, ...), so a sweep
cut off part-way leaves every cell with fewer seeds rather than some cells with none.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from idsrl.algo.config import ALGOS, Config, JsonDict, from_json_dict, resolve, to_json_dict
from idsrl.core.precision import cpu_record
from idsrl.errors import ConfigError
from idsrl.experiments import sweep_sizes
from idsrl.experiments.sweep_presets import PRESETS
from idsrl.experiments.sweep_runs import (
    EXTERNAL_ALGOS,
    checkpoint_step,
    pack_jobs,
    run_one,
    run_pool,
    run_state,
)


@dataclass
class SweepArgs:
    """Run a grid of training runs and plot their learning curves."""

    out: Path = Path("runs/sweep")
    """Root directory; each run goes to OUT/<env>[-sparse<s>]/<algo>/seed<k>."""
    preset: Literal["figure1", "sensitivity-eta", "study", "ablations", "exploration"] | None = None
    """A named grid (its values replace algos, envs, sparsities, seeds and steps; its
    overrides, arms and variants apply under --overrides, --arms and --variants; 'study' and
    'exploration' are lists of grids, run stage by stage)."""
    algos: list[str] = field(default_factory=lambda: ["ids", "sac"])
    """Algorithms of the grid: idsrl's presets, or 'sb3-sac' (Stable-Baselines3's SAC with
    the sac preset's settings, evaluated like idsrl runs; needs the bench extra)."""
    envs: list[str] = field(default_factory=lambda: ["Hopper-v5"])
    """Environment ids of the grid."""
    sparsities: list[float] = field(default_factory=lambda: [0.0])
    """Sparsities of the grid; 0 is the dense task, anything else the shipped sparse task."""
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2, 3])
    """Seeds of the grid."""
    steps: int = 100_000
    """Environment steps of every run."""
    overrides: JsonDict = field(default_factory=dict)
    """Further Config fields for every run, as JSON (e.g. '{"eval_episodes": 5}')."""
    arms: JsonDict = field(default_factory=dict)
    """Named algorithms, as JSON: each a preset ('algo') and changes to it (e.g.
    '{"ids-apart": {"algo": "ids", "bootstrap_prob": 0.5, "target_pool": "own"}}'). A name
    can go in --algos like a preset's; its runs go under OUT/<task>/<name>/."""
    variants: JsonDict = field(default_factory=dict)
    """Named settings as one more grid axis, as JSON (e.g. '{"eta10": {"ids_eta": 10},
    "lam1": {"ids_lambda": 1}}'): every run of the grid once per variant, under
    OUT/<variant>/."""
    backend: Literal["process", "ray"] = "process"
    """'process': a local process pool; 'ray': tasks on a Ray cluster (ray.init(address))."""
    workers: int = 1
    """Concurrent runs with the process backend."""
    threads_per_run: int = 0
    """torch threads of each run (0: cores / workers)."""
    ray_address: str | None = None
    """Ray cluster address (None: start or join a Ray instance on this machine, bound to
    127.0.0.1, without the dashboard)."""
    ray_cpus_per_run: float = 1.0
    """CPUs Ray reserves for each run."""
    ray_gpus_per_run: float = 0.0
    """GPUs Ray reserves for each run (a fraction shares one GPU)."""
    seeds_per_process: int = 1
    """Train up to this many seeds of one grid cell (algo, env, sparsity, variant) in one
    process, one batched learner (idsrl train --seeds); each still in its seed<k>/."""
    results: Path | None = None
    """Keep the results here too: each run's config.json and metrics.csv are copied to
    RESULTS/<its path under OUT> as soon as it finishes, and a run whose copy there is
    finished counts as done (the results tree in git says what is done)."""
    only: list[str] = field(default_factory=list)
    """Train only the runs whose path under OUT matches one of these glob patterns (e.g.
    '*/sac/*', 'Hopper-v5-sparse0.9/*/seed0'); the others are listed as 'skip' and left as
    they are (empty: every run)."""
    dry_run: bool = False
    """List the runs and their state without training."""
    figures: bool = True
    """After training, draw each task's curves.png (and figure.png over several tasks) into
    the results tree (or OUT without --results); --no-figures leaves the figures as they
    are, e.g. in a results tree whose README draws its own."""


def expand(args: SweepArgs) -> list[Config]:
    """The grid as resolved configs, one per run, each with its own ``out``; ordered seed by
    seed (see the module docstring). A run's settings, later ones winning: Config's defaults,
    the preset's overrides, its stage's, ``--overrides``, its arm's changes (``--arms``), its
    variant's."""
    values = dataclasses.asdict(args)
    preset: dict[str, Any] = PRESETS[args.preset] if args.preset is not None else {}
    not_grid = ("overrides", "variants", "stages", "algo_overrides", "arms")
    values.update({k: v for k, v in preset.items() if k not in not_grid})
    known = set(to_json_dict(Config()))
    variants: dict[str, JsonDict] = {**preset.get("variants", {}), **args.variants}
    arms: dict[str, JsonDict] = {**preset.get("arms", {}), **args.arms}
    for kind, named in (("variant", variants), ("arm", arms)):
        for name, settings in named.items():
            _check_named(kind, name, settings, known)
    _check_keys("--overrides", {**preset.get("overrides", {}), **args.overrides}, known)
    by_algo: dict[str, JsonDict] = preset.get("algo_overrides", {})
    configs = []
    for stage in preset.get("stages", [{}]):
        grid = {**values, **stage}
        _check_keys("a stage's overrides", stage.get("overrides", {}), known)
        base = to_json_dict(Config())
        base.update({**preset.get("overrides", {}), **stage.get("overrides", {}), **args.overrides})
        for seed in grid["seeds"]:
            for variant, changes in variants.items() or [("", {})]:
                root = Path(args.out) / variant if variant else Path(args.out)
                for env in grid["envs"]:
                    for sparsity in grid["sparsities"]:
                        task = _task_dir(grid, env, sparsity)
                        for algo in grid["algos"]:
                            arm = arms.get(algo, {})
                            preset_name = arm.get("algo", EXTERNAL_ALGOS.get(algo, algo))
                            run = dict(base, algo=preset_name, env=env, seed=seed,
                                       steps=grid["steps"])  # fmt: skip
                            run.update(by_algo.get(preset_name, {}))
                            run.update(arm)
                            run.update(changes)
                            run["sparsity"] = sparsity or None
                            run["out"] = str(root / task / algo / f"seed{seed}")
                            run["progress"] = False
                            configs.append(resolve(from_json_dict(run)))
    outs = [c.out for c in configs]
    twice = sorted({str(o) for o in outs if outs.count(o) > 1})
    if twice:
        raise ConfigError(f"the grid puts several runs in one directory: {twice[0]} (give "
                          "each stage with a 'task' name one env and one sparsity)")  # fmt: skip
    if args.preset is not None:
        dtypes = sorted({c.matmul_dtype for c in configs})
        if len(dtypes) != 1 or dtypes[0] == "auto":
            raise ConfigError(
                f"preset {args.preset!r} must run every cell in one pinned precision, got "
                f"matmul_dtype {', '.join(dtypes)}; set it in --overrides, not per variant"
            )
    return configs


def _check_keys(where: str, given: JsonDict, known: set[str]) -> None:
    """A clear error for settings that are not Config fields."""
    unknown = sorted(set(given) - known)
    if unknown:
        raise ConfigError(f"unknown config key(s) in {where}: {', '.join(unknown)}")


def _check_named(kind: str, name: str, settings: Any, known: set[str]) -> None:
    """A variant or arm must map Config fields to values and be a plain directory name; an
    arm names the idsrl preset it changes ('algo')."""
    if not isinstance(settings, dict):
        raise ConfigError(f"{kind} {name!r} must map config fields to values, got {settings!r}")
    if not name or Path(name).name != name or name in (".", ".."):
        raise ConfigError(f"{kind} names must be plain directory names, got {name!r}")
    _check_keys(name if kind == "variant" else f"arm {name!r}", settings, known)
    if kind == "arm":
        if name in ALGOS or name in EXTERNAL_ALGOS:
            raise ConfigError(f"arm {name!r} would hide the algorithm of that name; call it "
                              "something else")  # fmt: skip
        algo = settings.get("algo")
        if not isinstance(algo, str) or algo in EXTERNAL_ALGOS:
            raise ConfigError(f"arm {name!r} must name the idsrl preset it changes, e.g. "
                              f'{{"algo": "ids", ...}}, got algo {algo!r}')  # fmt: skip


def _task_dir(grid: dict[str, Any], env: str, sparsity: float) -> str:
    """A run's task directory: the stage's ``task`` name where it gives one (one env and one
    sparsity then), else ``<env>`` or ``<env>-sparse<s>``."""
    if "task" in grid:
        return str(grid["task"])
    return env if not sparsity else f"{env}-sparse{sparsity:g}"


def _run_ray(
    jobs: list[dict[str, Any]],
    args: SweepArgs,
    report: Callable[[Any], None],
    keep: dict[str, str],
) -> None:
    try:
        import ray
    except ImportError as exc:
        raise ConfigError("--backend ray needs ray: pip install 'ray>=2.9'") from exc
    if args.ray_address is None:
        # Start (or join) a Ray instance on this machine, reachable on localhost only, with no
        # dashboard.
        ray.init(ignore_reinit_error=True, include_dashboard=False,
                 _node_ip_address="127.0.0.1")  # fmt: skip
    else:
        ray.init(address=args.ray_address, ignore_reinit_error=True)
    remote = ray.remote(num_cpus=args.ray_cpus_per_run, num_gpus=args.ray_gpus_per_run)(run_one)
    threads = max(1, int(args.ray_cpus_per_run))
    pending = [remote.remote(j, threads, keep) for j in jobs]
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        for ref in done:
            report(ray.get(ref))


def run_sweep(args: SweepArgs) -> list[Config]:
    """Run every unfinished run of the grid, then plot one figure per task."""
    if args.workers < 1:
        raise ConfigError(f"workers must be >= 1, got {args.workers}")
    configs = expand(args)
    kept = {str(c.out): str(_kept_dir(args, c)) for c in configs} if args.results else {}
    states = [run_state(c, Path(kept[str(c.out)]) if kept else None) for c in configs]
    chosen = [selected(args, c) for c in configs]
    if args.only and not any(chosen):
        raise ConfigError(f"--only {' '.join(args.only)} matches no run of the grid (paths "
                          f"under OUT look like {_grid_path(args, configs[0])})")  # fmt: skip
    if args.seeds_per_process < 1:
        raise ConfigError(f"seeds_per_process must be >= 1, got {args.seeds_per_process}")
    picked = [(c, s) for c, s, keep in zip(configs, states, chosen, strict=True) if keep]
    todo = [to_json_dict(c) for c in pack_jobs([c for c, _ in picked], [s for _, s in picked],
                                                args.seeds_per_process)]  # fmt: skip
    runs = sum(1 for _, s in picked if s != "done")
    _print_listing(args, configs, states, chosen, kept)
    print(f"{len(configs)} runs, {runs} to train in {len(todo)} processes ({args.backend} "
          "backend)")  # fmt: skip
    if args.dry_run or not todo:
        if not args.dry_run and args.figures:
            plot_sweep(configs, _variants(args), kept)
        return configs
    from tqdm.auto import tqdm

    bar = tqdm(total=len(todo), unit="job", desc="sweep")

    def report(result: dict[str, Any]) -> None:
        bar.update(1)
        bar.write(f"{result['state']}: {result['out']} (final return {result.get('final')})")

    threads = _threads_per_run(args)
    try:
        if args.backend == "ray":
            _run_ray(todo, args, report, kept)
        else:
            run_pool(todo, args.workers, threads, report, kept)
    finally:
        bar.close()
    if args.figures:
        plot_sweep(configs, _variants(args), kept)
    return configs


def _print_listing(
    args: SweepArgs,
    configs: list[Config],
    states: list[str],
    chosen: list[bool],
    kept: dict[str, str],
) -> None:
    """One line per run (its state, or 'skip' outside ``--only``), an unfinished picked run
    with its expected minutes (:mod:`idsrl.experiments.sweep_sizes`; a partial one's for the
    steps after its checkpoint, at its own pace where it ran here), then their total."""
    done = []
    for config, state in zip(configs, states, strict=True):
        if state == "done":
            where = Path(kept.get(str(config.out), str(config.out)))
            run_dir = where if (where / "metrics.csv").is_file() else Path(str(config.out))
            finished = sweep_sizes.read_finished(_grid_parts(args, config), run_dir)
            done += [finished] if finished is not None else []
    here = None
    if args.backend != "ray":  # Ray's runs go to machines this one does not know
        here = (sweep_sizes.cpu_name(cpu_record()), _threads_per_run(args))
    estimates = []
    for config, state, keep in zip(configs, states, chosen, strict=True):
        line = f"{state if keep else 'skip':8s} {config.out}"
        if keep and state != "done":
            left = config.steps - (checkpoint_step(config) if state == "partial" else 0)
            parts = _grid_parts(args, config)
            own = sweep_sizes.read_pace(Path(str(config.out)), here) if state == "partial" else None
            found = sweep_sizes.estimate(parts, left, config.matmul_dtype, done, here, own)
            estimates.append(found)
            line += f"  {sweep_sizes.describe(found)}"
        print(line)
    print(sweep_sizes.summary(estimates, done, args.workers, here))


def _threads_per_run(args: SweepArgs) -> int:
    """torch's threads in each run: ``--threads-per-run``, or the cores over the workers."""
    return args.threads_per_run or max(1, (os.cpu_count() or 1) // args.workers)


def _grid_parts(args: SweepArgs, config: Config) -> tuple[str, ...]:
    """``config``'s run directory under OUT as path parts ([variant,] task, algo, seed<k>)."""
    return tuple(_grid_path(args, config).split("/"))


def _grid_path(args: SweepArgs, config: Config) -> str:
    """``config``'s run directory relative to OUT, as ``--only`` matches it."""
    assert config.out is not None
    return Path(config.out).relative_to(args.out).as_posix()


def selected(args: SweepArgs, config: Config) -> bool:
    """Whether ``--only`` picks ``config``'s run (every run without patterns)."""
    from fnmatch import fnmatchcase

    path = _grid_path(args, config)
    return not args.only or any(fnmatchcase(path, pattern) for pattern in args.only)


def _kept_dir(args: SweepArgs, config: Config) -> Path:
    """Where ``--results`` keeps ``config``'s run: its path under OUT, under RESULTS."""
    assert args.results is not None and config.out is not None
    return Path(args.results) / Path(config.out).relative_to(args.out)


def _variants(args: SweepArgs) -> dict[str, JsonDict]:
    preset = PRESETS[args.preset] if args.preset is not None else {}
    return {**preset.get("variants", {}), **args.variants}


def plot_sweep(
    configs: Iterable[Config],
    variants: dict[str, JsonDict] | None = None,
    kept: dict[str, str] | None = None,
) -> None:
    """One learning-curve figure per task directory (all algorithms, mean ± std over seeds)
    and, over several tasks, ``figure.png`` in the Figure 1 layout; with variants also one
    figure per task across them, a line per (algorithm, variant). With ``kept``
    (``--results``) the figures are drawn from, and written into, the results tree. Without
    matplotlib the sweep says so and draws nothing (its runs are complete without figures)."""
    import importlib.util

    from idsrl.experiments.plot import PlotArgs, plot_curves

    if importlib.util.find_spec("matplotlib") is None:
        print("no figures: plotting needs matplotlib (pip install 'idsrl[plot]')")
        return

    by_task: dict[Path, list[Path]] = {}
    roots: set[Path] = set()
    for c in configs:
        assert c.out is not None
        run = Path(kept[str(c.out)]) if kept else Path(c.out)
        if (run / "metrics.csv").is_file():
            by_task.setdefault(run.parent.parent, []).append(run)
            roots.add(run.parent.parent.parent)
    for task, runs in by_task.items():
        plot_curves(PlotArgs(runs=runs, out=task / "curves.png", title=task.name))
    if len(by_task) > 1 and not variants:
        for root in roots:
            runs = [r for task, rs in by_task.items() if task.parent == root for r in rs]
            plot_curves(PlotArgs(runs=runs, out=root / "figure.png", layout="grid"))
    if not variants:
        return
    keys = tuple(sorted({k for settings in variants.values() for k in settings}))
    across: dict[tuple[Path, str], list[Path]] = {}
    for task, runs in by_task.items():
        across.setdefault((task.parent.parent, task.name), []).extend(runs)
    for (root, name), runs in across.items():
        plot_curves(
            PlotArgs(
                runs=runs, out=root / f"{name}-variants.png", title=name, group_by=("algo", *keys)
            )
        )
