"""The ``t2m`` entry point: one sub-command per stage.

Each stage lives in its own module under ``t2m/cli`` with two functions,
``add_parser(subparsers)`` and ``run(args) -> int``; this module only wires them
up and turns a :class:`~t2m.errors.T2MError` (and an argparse usage error) into
one line ``t2m: error: ...`` and exit code 2. Ctrl-C (SIGINT) exits 130,
SIGTERM (``timeout``, ``docker stop``, SLURM) 143 and SIGHUP (the terminal
closed) 129, each with one line and after the same clean-up: SIGTERM and SIGHUP
are raised as :class:`Terminated`, a KeyboardInterrupt, so every ``finally`` /
``with`` block runs as it does for Ctrl-C. A native library that puts its own
handler on them is undone where it is imported (:mod:`t2m.signals`); an
interrupt that a library's import turned into another exception (pybind11
modules raise ``ImportError: initialization failed`` from it) still exits as
the interrupt.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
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
#: The signals raised as :class:`Terminated` (SIGHUP where the platform has it).
TERMINATING = tuple(s for s in (signal.SIGTERM, getattr(signal, "SIGHUP", None)) if s is not None)


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised where the program is, so that clean-up runs as for Ctrl-C."""

    def __init__(self, signum: int = signal.SIGTERM):
        super().__init__(signum)
        self.signum = int(signum)


class ArgumentParser(argparse.ArgumentParser):
    """argparse with its usage errors in t2m's one-line form (exit 2)."""

    def error(self, message: str) -> NoReturn:
        where = self.prog.removeprefix("t2m").strip()
        hint = f"`t2m {where} --help`" if where else "`t2m --help`"
        self.exit(EXIT_USAGE, f"t2m: error: {where + ': ' if where else ''}{message} (see {hint})\n")


def _raise_terminated(signum: int, frame: Any) -> None:
    raise Terminated(signum)


def _interrupt_in(exc: BaseException) -> KeyboardInterrupt | None:
    """The KeyboardInterrupt (or :class:`Terminated`) ``exc`` was raised from or during, if any."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


def _stopped(stop: KeyboardInterrupt) -> int:
    """The one line and exit code of a stop: Ctrl-C 130, SIGTERM 143, SIGHUP 129."""
    if isinstance(stop, Terminated):
        print(f"t2m: terminated ({signal.Signals(stop.signum).name})", file=sys.stderr)
        return 128 + stop.signum
    print("t2m: interrupted", file=sys.stderr)
    return EXIT_SIGINT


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
    """Parse ``argv``, run the stage; T2MError -> exit 2, Ctrl-C -> 130, SIGTERM -> 143, SIGHUP -> 129."""
    # a signal the caller ignores stays ignored (`nohup` ignores SIGHUP so that the run outlives the terminal)
    previous = {s: signal.signal(s, _raise_terminated) for s in TERMINATING if signal.getsignal(s) != signal.SIG_IGN}
    try:
        return _main(argv)
    except KeyboardInterrupt as stop:  # also while the parser is built (imports) or the arguments parsed
        return _stopped(stop)
    except BrokenPipeError:  # the reader of stdout went away (`t2m odometry ... | head`): what was written stands
        _silence_stdout()
        return 128 + signal.SIGPIPE
    except Exception as exc:
        stop = _interrupt_in(exc)  # an interrupt a library's import or clean-up turned into its own error
        if stop is None:
            raise
        return _stopped(stop)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's last flush does not fail on the closed pipe again."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stdout.fileno())
    except (OSError, ValueError):  # not a file descriptor (a replaced sys.stdout): nothing to redirect
        pass


def _main(argv: list[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # the command line as given (WS/run.log)
    setup_logging(args.verbose, args.quiet)
    from t2m.cli import OPENMP

    if OPENMP.get("warning"):
        logging.getLogger("t2m.cli").warning("%s", OPENMP["warning"])
    try:
        check_paths(args)
        return int(args._run(args) or 0)
    except T2MError as exc:
        print(f"t2m: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
