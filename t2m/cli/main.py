"""The ``t2m`` entry point: one sub-command per stage.

Each stage lives in its own module under ``t2m/cli`` with two functions,
``add_parser(subparsers)`` and ``run(args) -> int``; this module only wires them
up and turns a :class:`~t2m.errors.T2MError` into one line and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from t2m import __version__
from t2m.errors import T2MError

# Stage modules, in the order `t2m --help` lists them.
STAGES = ("synth", "info", "rectify", "depth", "track", "gate", "odometry", "graph", "map", "run", "export", "render", "perturb", "eval", "demo")

EXIT_USAGE = 2


def add_common(parser: argparse.ArgumentParser) -> None:
    """Options every stage accepts: configuration and verbosity."""
    parser.add_argument("--config", metavar="FILE", help="YAML configuration (subset of configs/default.yaml)")
    parser.add_argument(
        "--set",
        dest="overrides",
        metavar="SECTION.KEY=VALUE",
        action="append",
        default=[],
        help="override one configuration value (repeatable)",
    )
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors, no progress bars")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="t2m",
        description="Online deformable stereo SLAM for robot-assisted surgery (Track2Map).",
    )
    parser.add_argument("--version", action="version", version=f"t2m {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in STAGES:
        module = importlib.import_module(f"t2m.cli.{name}")
        sp = module.add_parser(sub)
        add_common(sp)
        sp.set_defaults(_run=module.run)
    return parser


def setup_logging(verbose: bool = False, quiet: bool = False) -> None:
    level = logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO
    logging.basicConfig(level=level, format="%(levelname).1s %(name)s: %(message)s", stream=sys.stderr, force=True)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.verbose, args.quiet)
    try:
        return int(args._run(args) or 0)
    except T2MError as exc:
        print(f"t2m: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("t2m: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
