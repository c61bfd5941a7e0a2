"""``idsrl`` command line: train, evaluate, calibrate, plot, table, sweep, bench, docs-tables.
Flags come from the dataclasses."""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import tyro

from idsrl.algo.config import Config
from idsrl.errors import ConfigError, IdsrlError, NonFiniteError, TrainingInterrupted

#: Exit codes: 0 done; 1 the run failed (NaN/inf, I/O error); 2 bad input (usage, config,
#: checkpoint, env); 128 + signal number when SIGINT (130) or SIGTERM (143) stopped a run.
EXIT_FAILED, EXIT_USAGE = 1, 2


@dataclass
class TrainCommand:
    """Train an agent (IDS by default) and print its final greedy evaluation."""

    config: Annotated[Config, tyro.conf.arg(name="")]
    resume: Path | None = None
    """Continue the run saved in this directory (its saved config is the default of every
    flag; only the session's fields may change: --steps, --out, --device, --checkpoint-every,
    --progress, --tensorboard, --compile, --threads)."""
    overwrite: bool = False
    """Replace the run already in --out instead of refusing."""
    config_file: Annotated[Path | None, tyro.conf.arg(name="config", metavar="FILE")] = None
    """A JSON file of config fields (e.g. {"algo": "sac", "steps": 50000}); flags given on the
    command line override its values. A run's config.json works too."""


@dataclass
class EvaluateCommand:
    """Run the greedy policy of a saved run and print its return."""

    run_dir: tyro.conf.Positional[Path]
    """Run directory (or a checkpoint file)."""
    episodes: int = 10
    """Evaluation episodes."""
    seed: int | None = None
    """Reset seed of the first episode (episode i uses seed + i); default: the run's own
    evaluation start states, 10000 + 1000 * its seed."""
    device: str = "auto"
    """'auto', 'cpu' or 'cuda'."""
    video: Path | None = None
    """Also render the greedy episodes offscreen into this .gif or .mp4 (MuJoCo through EGL,
    else OSMesa; needs pip install 'idsrl[video]')."""
    video_size: tuple[int, int] = (480, 480)
    """Width and height of the video's frames, in pixels."""


def _train(cmd: TrainCommand) -> int:
    from idsrl.agent import train, train_seeds

    if cmd.config.seeds is not None:
        results = train_seeds(cmd.config, resume=cmd.resume is not None,
                              overwrite=cmd.overwrite)  # fmt: skip
        for seed, result in zip(cmd.config.seeds, results, strict=True):
            _print_result(result.metrics, cmd.config.eval_episodes, f"seed {seed}: ")
        if results and results[0].metrics:
            total = sum(r.metrics[-1]["env_steps_per_s"] for r in results)
            print(f"{len(results)} seeds in one process: {total:.0f} env-steps/s in all")
        if cmd.config.out is not None:
            first = Path(cmd.config.out) / f"seed{cmd.config.seeds[0]}"
            print(f"runs saved in {cmd.config.out}/seed<k> ({_saved(first)})")
        return 0
    result = train(cmd.config, resume=cmd.resume is not None, overwrite=cmd.overwrite)
    _print_result(result.metrics, cmd.config.eval_episodes)
    if result.run_dir is not None:
        print(f"run saved in {result.run_dir} ({_saved(Path(result.run_dir))})")
    return 0


def _saved(run_dir: Path) -> str:
    """The outputs a run directory holds, as the line after training lists them."""
    names = [("metrics.csv", "metrics.csv"), ("tb", "tb/"), ("checkpoints", "checkpoints/")]
    found = [shown for name, shown in names if (run_dir / name).exists()]
    return ", ".join(found) if found else "empty"


def _print_result(metrics: list[dict[str, float]], episodes: int, prefix: str = "") -> None:
    if not metrics:
        return
    last = metrics[-1]
    dense = ""
    if last["eval_dense_return_mean"] != last["eval_return_mean"]:
        dense = f" (dense {last['eval_dense_return_mean']:.1f})"
    print(
        f"{prefix}final evaluation at step {int(last['step'])}: return "
        f"{last['eval_return_mean']:.1f} ± {last['eval_return_std']:.1f}{dense} over "
        f"{episodes} episodes; realised UTD {last['utd']:.2f}; "
        f"{last['env_steps_per_s']:.0f} env-steps/s"
    )


def _evaluate(cmd: EvaluateCommand) -> int:
    from idsrl.agent import Agent

    if cmd.video is not None:
        from idsrl.experiments.video import check_video_path

        check_video_path(cmd.video)  # a bad file name fails before the agent is loaded
    agent = Agent.load(cmd.run_dir, device=cmd.device)
    if cmd.video is not None:
        from idsrl.experiments.video import record_video

        width, height = cmd.video_size
        res = record_video(agent, cmd.video, cmd.episodes, cmd.seed, width=width,
                           height=height)  # fmt: skip
        dense = ""
        if "dense_return_mean" in res:
            dense = f" (dense {res['dense_return_mean']:.1f} ± {res['dense_return_std']:.1f})"
        print(
            f"{agent.config.algo} on {_task(agent.config)}: return {res['return_mean']:.1f} ± "
            f"{res['return_std']:.1f}{dense} over {cmd.episodes} episodes; wrote {cmd.video} "
            f"({int(res['frames'])} frames at {res['fps']:g} fps)"
        )
        return 0
    res = agent.evaluate(cmd.episodes, cmd.seed)
    print(
        f"{agent.config.algo} on {_task(agent.config)}: return {res['eval_return_mean']:.1f} ± "
        f"{res['eval_return_std']:.1f} (dense {res['eval_dense_return_mean']:.1f} ± "
        f"{res['eval_dense_return_std']:.1f}) over {cmd.episodes} episodes"
    )
    return 0


def _task(config: Config) -> str:
    """The task as the lines after evaluation name it: 'Hopper-v5', 'Hopper-v5, sparse 0.9'."""
    if config.sparsity:
        return f"{config.env}, sparse {config.sparsity:g}"
    if config.sparse_threshold is not None:
        return f"{config.env}, tau={config.sparse_threshold:g}"
    return config.env


def _flag_value(argv: Sequence[str], flag: str) -> str | None:
    """The value of ``--flag VALUE`` or ``--flag=VALUE`` in ``argv`` (the last one wins)."""
    found = None
    for i, arg in enumerate(argv):
        if arg == "--":
            break
        if arg == flag and i + 1 < len(argv):
            found = argv[i + 1]
        elif arg.startswith(flag + "="):
            found = arg.split("=", 1)[1]
    return None if found == "None" else found


def _train_defaults(argv: Sequence[str]) -> TrainCommand | None:
    """With --resume DIR the saved config, with --config FILE the file's config, becomes the
    default of every train flag (so flags on the command line override it)."""
    resume, config_file = _flag_value(argv, "--resume"), _flag_value(argv, "--config")
    if resume is not None and config_file is not None:
        raise ConfigError("give --resume DIR or --config FILE, not both (a resumed run keeps "
                          "its saved config)")  # fmt: skip
    if resume is not None:
        from idsrl.training.rundir import is_seeds_root, resume_config, resume_seeds_config

        root = Path(resume)
        config = resume_seeds_config(root) if is_seeds_root(root) else resume_config(root)
        return TrainCommand(config=config, resume=root)
    if config_file is not None:
        from idsrl.algo.config import load_json

        return TrainCommand(config=load_json(Path(config_file)), config_file=Path(config_file))
    return None


def _interrupted(exc: TrainingInterrupted) -> int:
    print(f"idsrl: {exc}", file=sys.stderr)
    return exc.exit_code


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``idsrl`` command."""
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        if args and args[0] == "train":
            default = _train_defaults(args[1:])
            if default is None:
                cmd = tyro.cli(TrainCommand, args=args[1:], prog="idsrl train")
            else:
                cmd = tyro.cli(TrainCommand, args=args[1:], default=default, prog="idsrl train")
            if cmd.resume is not None:
                cmd = dataclasses.replace(
                    cmd, config=dataclasses.replace(cmd.config, out=cmd.resume)
                )
            return _train(cmd)
        from idsrl.docs_tables import DocsTablesArgs, run_docs_tables
        from idsrl.envs.calibrate import CalibrateArgs, run_calibrate
        from idsrl.experiments.bench import BenchArgs
        from idsrl.experiments.bench_run import run_bench
        from idsrl.experiments.plot import PlotArgs, plot_curves
        from idsrl.experiments.sweep import SweepArgs, run_sweep
        from idsrl.experiments.table import TableArgs, run_table

        # Each subcommand: its typed arguments, and the function that runs them.
        commands: dict[str, tuple[type, Callable[[Any], object]]] = {
            "train": (TrainCommand, _train),
            "evaluate": (EvaluateCommand, _evaluate),
            "calibrate": (CalibrateArgs, run_calibrate),
            "plot": (PlotArgs, plot_curves),
            "table": (TableArgs, run_table),
            "sweep": (SweepArgs, run_sweep),
            "bench": (BenchArgs, run_bench),
            "docs-tables": (DocsTablesArgs, run_docs_tables),
        }
        chosen = tyro.extras.subcommand_cli_from_dict(
            {name: kind for name, (kind, _) in commands.items()},
            args=args,
            prog="idsrl",
            description="Information-directed exploration for continuous-control RL.",
        )
        for kind, run in commands.values():
            if isinstance(chosen, kind):
                code = run(chosen)
                return code if isinstance(code, int) else 0
        raise AssertionError(f"unhandled command {chosen!r}")
    except TrainingInterrupted as exc:
        return _interrupted(exc)
    except NonFiniteError as exc:
        print(f"idsrl: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except IdsrlError as exc:
        print(f"idsrl: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:  # disk full, permissions, a path that is not a directory, ...
        print(f"idsrl: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print("idsrl: interrupted (before training started, or by a second signal); the "
              "checkpoints already written are intact", file=sys.stderr)  # fmt: skip
        return 130


if __name__ == "__main__":
    sys.exit(main())
