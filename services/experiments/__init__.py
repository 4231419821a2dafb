"""The paper's experiments (Sec. VI): pushing, human interference, the p_plus sweep and a varying task."""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

NAMES = ("pushing", "hrc", "sweep", "varying")


def run_experiment(args: argparse.Namespace) -> int:
    """`upaa experiment NAME`: run it into args.out (default out/experiments/NAME); 130 on Ctrl-C."""
    from upaa.services.experiments.base import Experiment, ExperimentError

    module = importlib.import_module(f"upaa.services.experiments.{args.name}")
    exp = Experiment(args.name, Path(args.out or f"out/experiments/{args.name}"), args)
    try:
        outputs = module.run(exp)
    except KeyboardInterrupt:
        exp.finish([], status="interrupted")
        print(f"upaa: interrupted; finished runs are in {exp.out} (rerun with --resume)", file=sys.stderr)
        return 130
    except ExperimentError as exc:
        exp.finish([], status="failed")
        print(f"upaa: {exc}", file=sys.stderr)
        return 2
    except BaseException:
        exp.finish([], status="failed")
        raise
    exp.finish(outputs)
    exp.log(f"{args.name}: wrote {', '.join(p.name for p in outputs)} to {exp.out}")
    return 0
