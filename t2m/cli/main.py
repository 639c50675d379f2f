"""The ``t2m`` entry point: one sub-command per stage.

Each stage lives in its own module under ``t2m/cli`` with two functions,
``add_parser(subparsers)`` and ``run(args) -> int``; this module only wires them
up and turns a :class:`~t2m.errors.T2MError` (and an argparse usage error) into
one line ``t2m: error: ...`` and exit code 2. Ctrl-C (SIGINT) exits 130 and
SIGTERM (``timeout``, ``docker stop``, SLURM) 143, each with one line and after
the same clean-up: SIGTERM is raised as :class:`Terminated`, a KeyboardInterrupt,
so every ``finally`` / ``with`` block runs as it does for Ctrl-C.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import signal
import sys
from typing import Any, NoReturn

from t2m import __version__
from t2m.cli.common import check_paths
from t2m.errors import T2MError

# Stage modules, in the order `t2m --help` lists them.
STAGES = ("synth", "info", "rectify", "depth", "track", "gate", "odometry", "graph", "map", "run", "export", "render",
          "perturb", "eval", "batch", "demo", "report", "view")

EXIT_USAGE = 2
EXIT_SIGINT = 128 + signal.SIGINT  # 130
EXIT_SIGTERM = 128 + signal.SIGTERM  # 143


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the program is, so that clean-up runs as for Ctrl-C."""


class ArgumentParser(argparse.ArgumentParser):
    """argparse with its usage errors in t2m's one-line form (exit 2)."""

    def error(self, message: str) -> NoReturn:
        where = self.prog.removeprefix("t2m").strip()
        hint = f"`t2m {where} --help`" if where else "`t2m --help`"
        self.exit(EXIT_USAGE, f"t2m: error: {where + ': ' if where else ''}{message} (see {hint})\n")


def _raise_terminated(signum: int, frame: Any) -> None:
    raise Terminated()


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
    parser = ArgumentParser(
        prog="t2m",
        description="Online deformable stereo SLAM for robot-assisted surgery (Track2Map).",
    )
    parser.add_argument("--version", action="version", version=f"t2m {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=ArgumentParser)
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
    """Parse ``argv``, run the stage; T2MError -> exit 2, Ctrl-C -> 130, SIGTERM -> 143 (one line each)."""
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        return _main(argv)
    except Terminated:
        print("t2m: terminated (SIGTERM)", file=sys.stderr)
        return EXIT_SIGTERM
    except KeyboardInterrupt:  # also while the parser is built (imports) or the arguments parsed
        print("t2m: interrupted", file=sys.stderr)
        return EXIT_SIGINT
    finally:
        signal.signal(signal.SIGTERM, previous)


def _main(argv: list[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.verbose, args.quiet)
    try:
        check_paths(args)
        return int(args._run(args) or 0)
    except T2MError as exc:
        print(f"t2m: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
