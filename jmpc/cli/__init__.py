"""``jmpc`` command line: a thin layer over the library.

Each subcommand lives in ``jmpc/cli/<name>.py`` with ``add_parser(subparsers)`` (which sets
``func``). Any :class:`~jmpc.errors.JmpcError` is printed as one line and exits with code 2.
"""
from __future__ import annotations

import argparse
import importlib
import sys

SUBCOMMANDS = ("data", "sysid", "control", "tune", "evaluate", "report", "demo")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, like JmpcError
        self.exit(2, f"jmpc: error: {message}\n")


def import_modules(mods) -> None:
    """Import modules that register components or benchmarks; a missing one is a one-line error."""
    from jmpc.errors import JmpcError

    for mod in mods:
        try:
            importlib.import_module(mod)
        except ImportError as e:
            raise JmpcError(f"cannot import {mod!r}: {e}") from None


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="jmpc", description="Automatic synthesis of data-driven MPC controllers in JAX.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in SUBCOMMANDS:
        try:
            mod = importlib.import_module(f"jmpc.cli.{name}")
        except ModuleNotFoundError as e:
            if e.name != f"jmpc.cli.{name}":
                raise
            continue
        mod.add_parser(sub)
    return parser


def _log_to_stderr() -> None:
    """jmpc's warnings go to stderr as ``jmpc: warning: ...``, on their own handler: SMAC reconfigures the
    root logger (level ERROR, a handler on stdout), which would otherwise drop them or mix them into --json."""
    import logging

    class Stderr(logging.StreamHandler):   # the sys.stderr of the moment (a caller may have swapped it)
        stream = property(lambda self: sys.stderr, lambda self, value: None)

    log = logging.getLogger("jmpc")
    if not any(getattr(h, "_jmpc", False) for h in log.handlers):
        h = Stderr()
        h.setFormatter(logging.Formatter("jmpc: %(levelname)s: %(message)s"))
        h._jmpc = True
        log.addHandler(h)
    log.setLevel(logging.WARNING)
    log.propagate = False


def main(argv=None) -> int:
    from jmpc import runtime
    from jmpc.errors import JmpcError

    try:   # the command line's process defaults, before JAX starts (importing jmpc sets none)
        runtime.configure(command_line=True)
    except ValueError as e:
        print(f"jmpc: error: {e}", file=sys.stderr)
        return 2
    args = build_parser().parse_args(argv)
    _log_to_stderr()
    try:
        rc = args.func(args)
    except JmpcError as e:
        print(f"jmpc: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jmpc: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
