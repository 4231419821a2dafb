"""`upaa bench` and `upaa experiment`: the benchmarks, and the paper's experiments with their figures."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from upaa.services.bench.runner import BENCH_NAMES
from upaa.services.cli.options import ENVS, add_config_args
from upaa.services.experiments import NAMES as EXPERIMENTS


def jobs_count(text: str) -> int:
    """--jobs: a whole number >= 1."""
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"--jobs must be a whole number >= 1, got {text!r}")
    return n


def cmd_bench(args: argparse.Namespace) -> int:
    from upaa.services.bench.runner import run_benchmarks

    return run_benchmarks(args.which, Path(args.out), args)


def cmd_experiment(args: argparse.Namespace) -> int:
    from upaa.services.experiments import run_experiment

    return run_experiment(args)


def add_parsers(sub: Any) -> None:
    p = sub.add_parser("bench", help="benchmarks: JSON and a markdown table per sub-benchmark")
    names = ", ".join(BENCH_NAMES)
    p.add_argument("which", nargs="*", default=[], help=f"any of {names} (default: all but soak)")
    p.add_argument("--out", default="out/bench", help="output folder")
    p.add_argument("--ticks", type=int, default=20000, help="controller ticks timed by `core`")
    p.add_argument("--pings", type=int, default=5000, help="pings per transport probe (at 500 Hz)")
    p.add_argument("--loop-s", type=float, default=65.0, help="seconds of realtime run per `loop` setting")
    p.add_argument("--loop-env", choices=["pointmass", "mujoco"], default="pointmass")
    p.add_argument("--loop-view", choices=["both", "off", "on"], default="both",
                   help="loop: without `upaa view`, with it (needs upaa[view]), or both")  # fmt: skip
    p.add_argument("--host-s", type=float, default=20.0, help="seconds per phase of `host` (idle, busy)")
    p.add_argument("--duration", type=float, default=600.0, help="seconds per phase of `soak` (alone, busy)")
    p.add_argument("--lowlatency", choices=["both", "off", "on"], default="both",
                   help="Zenoh transport settings measured by transport and loop")  # fmt: skip
    p.add_argument(
        "--profile", action="store_true", help="loop: one more run with py-spy on controller and robot"
    )
    add_config_args(p)
    p.set_defaults(handler=cmd_bench)

    p = sub.add_parser("experiment", help="reproduce the paper's experiments: runs, tables, figures")
    p.add_argument("name", choices=EXPERIMENTS)
    p.add_argument("--out", help="output folder (default out/experiments/NAME)")
    p.add_argument("--env", choices=ENVS, help="robot.env (default from config)")
    p.add_argument("--distributed", action="store_true", help="run over Zenoh, in lockstep")
    p.add_argument("--resume", action="store_true", help="skip runs already finished in --out")
    p.add_argument("--jobs", type=jobs_count, default=1, metavar="N",
                   help="sweep: N runs at a time in worker processes (in process only)")  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--masses", default="1,3,5", help="sweep: box masses [kg]")
    p.add_argument("--frictions", default="0.2,0.4,0.6", help="sweep: box frictions mu")
    p.add_argument("--laws", default="headroom,literal", help="sweep: controller.p_plus_law values")
    p.add_argument("--bisect-steps", type=int, default=7, help="hrc: bisection steps on human_peak_n")
    add_config_args(p)
    p.set_defaults(handler=cmd_experiment)
