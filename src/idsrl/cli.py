"""``idsrl`` command line: train, evaluate, calibrate, bench. Flags come from the dataclasses."""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from idsrl.config import Config
from idsrl.errors import IdsrlError


@dataclass
class TrainCommand:
    """Train an agent (IDS by default) and print its final greedy evaluation."""

    config: Annotated[Config, tyro.conf.arg(name="")]
    resume: Path | None = None
    """Continue the run saved in this directory (its saved config is the default of every
    flag; only --steps, --device, --progress, --tensorboard, --checkpoint-every, --compile,
    --threads may change)."""
    overwrite: bool = False
    """Replace the run already in --out instead of refusing."""


@dataclass
class EvaluateCommand:
    """Run the greedy policy of a saved run and print its return."""

    run_dir: tyro.conf.Positional[Path]
    """Run directory (or a checkpoint file)."""
    episodes: int = 10
    """Evaluation episodes."""
    seed: int = 10_000
    """Seed of the first episode (episode i uses seed + i)."""
    device: str = "auto"
    """'auto', 'cpu' or 'cuda'."""


def _train(cmd: TrainCommand) -> int:
    from idsrl.agent import train

    result = train(cmd.config, resume=cmd.resume is not None, overwrite=cmd.overwrite)
    if result.metrics:
        last = result.metrics[-1]
        dense = ""
        if last["eval_dense_return_mean"] != last["eval_return_mean"]:
            dense = f" (dense {last['eval_dense_return_mean']:.1f})"
        print(
            f"final evaluation at step {int(last['step'])}: return "
            f"{last['eval_return_mean']:.1f} ± {last['eval_return_std']:.1f}{dense} over "
            f"{cmd.config.eval_episodes} episodes; realised UTD {last['utd']:.2f}; "
            f"{last['env_steps_per_s']:.0f} env-steps/s"
        )
    if result.run_dir is not None:
        print(f"run saved in {result.run_dir} (metrics.csv, tb/, checkpoints/)")
    return 0


def _evaluate(cmd: EvaluateCommand) -> int:
    from idsrl.agent import Agent

    agent = Agent.load(cmd.run_dir, device=cmd.device)
    res = agent.evaluate(cmd.episodes, cmd.seed)
    print(
        f"{agent.config.algo} on {agent.config.env}: return {res['eval_return_mean']:.1f} ± "
        f"{res['eval_return_std']:.1f} (dense {res['eval_dense_return_mean']:.1f} ± "
        f"{res['eval_dense_return_std']:.1f}) over {cmd.episodes} episodes"
    )
    return 0


def _resume_defaults(argv: Sequence[str]) -> TrainCommand | None:
    """With --resume DIR, the saved config becomes the default of every train flag."""
    for i, arg in enumerate(argv):
        value = None
        if arg == "--resume" and i + 1 < len(argv):
            value = argv[i + 1]
        elif arg.startswith("--resume="):
            value = arg.split("=", 1)[1]
        if value is not None and value != "None":
            from idsrl.agent import resume_config

            config = resume_config(Path(value))
            return TrainCommand(config=config, resume=Path(value))
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``idsrl`` command."""
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        if args and args[0] == "train":
            default = _resume_defaults(args[1:])
            if default is None:
                cmd = tyro.cli(TrainCommand, args=args[1:], prog="idsrl train")
            else:
                cmd = tyro.cli(TrainCommand, args=args[1:], default=default, prog="idsrl train")
            if cmd.resume is not None:
                cmd = dataclasses.replace(
                    cmd, config=dataclasses.replace(cmd.config, out=cmd.resume)
                )
            return _train(cmd)
        from idsrl.bench import BenchArgs, run_bench
        from idsrl.envs.calibrate import CalibrateArgs, run_calibrate
        from idsrl.plot import PlotArgs, plot_curves
        from idsrl.sweep import SweepArgs, run_sweep

        chosen = tyro.extras.subcommand_cli_from_dict(
            {
                "train": TrainCommand,
                "evaluate": EvaluateCommand,
                "calibrate": CalibrateArgs,
                "plot": PlotArgs,
                "sweep": SweepArgs,
                "bench": BenchArgs,
            },
            args=args,
            prog="idsrl",
            description="Information-directed exploration for continuous-control RL.",
        )
        if isinstance(chosen, EvaluateCommand):
            return _evaluate(chosen)
        if isinstance(chosen, CalibrateArgs):
            run_calibrate(chosen)
            return 0
        if isinstance(chosen, PlotArgs):
            plot_curves(chosen)
            return 0
        if isinstance(chosen, SweepArgs):
            run_sweep(chosen)
            return 0
        if isinstance(chosen, BenchArgs):
            run_bench(chosen)
            return 0
        raise AssertionError(f"unhandled command {chosen!r}")
    except IdsrlError as exc:
        print(f"idsrl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("idsrl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
