"""The ``actintrack`` console script: parse options, call the API, report every failure in one line.

Exit codes (README, "Exit codes and failures"): 0 done; 1 some runs of a
``sweep`` or ``batch`` failed (the others are kept); 2 bad input, bad option or
unusable output folder (missing, unwritable, a file, locked by another run, disk
full); 3 numerical failure; 70 internal error (a bug); 130 SIGINT; 143 SIGTERM.
``--debug`` adds the traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import pkgutil
import signal
import sys
import threading
import traceback
import warnings

from . import __version__, outputs
from . import commands as _commands_pkg
from .errors import ActintrackError, NumericalError, Terminated, os_error_text

#: Exit code of an unexpected exception (sysexits' EX_SOFTWARE).
INTERNAL_ERROR = 70


class _HelpFormatter(argparse.HelpFormatter):
    """Show an option's default unless its help already says it or it has none."""

    def _get_help_string(self, action):
        text = action.help or ""
        if ("default" in text.lower() or action.default in (None, False, argparse.SUPPRESS)
                or not action.option_strings):
            return text
        return f"{text} (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    """argparse, with a usage error in one line (the usage itself is in ``--help``)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _discover():
    found = []
    for info in pkgutil.iter_modules(_commands_pkg.__path__):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{_commands_pkg.__name__}.{info.name}")
        if hasattr(module, "NAME") and hasattr(module, "run"):
            found.append(module)
    return sorted(found, key=lambda m: getattr(m, "ORDER", 100))


_DEBUG_HELP = "on a failure, print the Python traceback as well as the one-line error"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="actintrack",
        description="Actin filaments in shear flow: movies, simulations, regimes, persistence length.",
    )
    parser.add_argument("--version", action="version", version=f"actintrack {__version__}")
    parser.add_argument("--debug", action="store_true", help=_DEBUG_HELP)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in _discover():
        p = sub.add_parser(module.NAME, help=module.HELP, description=getattr(module, "DESCRIPTION", module.HELP),
                           formatter_class=_HelpFormatter)
        module.add_arguments(p)
        # Also accepted after the subcommand; SUPPRESS keeps a --debug given before it.
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=_DEBUG_HELP)
        p.set_defaults(_run=module.run, _name=module.NAME)
    return parser


def _raise_terminated(signum, frame):
    outputs.note_stop(signum)
    raise Terminated(signum)


def _raise_interrupt(signum, frame):
    outputs.note_stop(signum)
    raise KeyboardInterrupt


def _install_sigterm() -> None:
    """SIGTERM raises :class:`Terminated` (staging folders are removed as for Ctrl-C), SIGINT
    ``KeyboardInterrupt``; both are recorded too, so that a run whose exception something
    swallowed (an import, a library's broad ``except``) still publishes nothing and exits 143 / 130."""
    outputs.clear_stop()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _raise_terminated)
        signal.signal(signal.SIGINT, _raise_interrupt)
        sys.unraisablehook = _QuietStops(sys.unraisablehook)


class _QuietStops:
    """``sys.unraisablehook`` while a subcommand runs: a stop raised where Python cannot pass it on
    (numba's cache callback, through ctypes, when SIGTERM arrives during a compile) is not printed
    as a traceback; the handler recorded it, and the run still ends with the one-line error. Any
    other unraisable exception goes to the hook found before."""

    def __init__(self, previous):
        self.previous = previous

    def __call__(self, unraisable) -> None:
        if isinstance(unraisable.exc_value, (Terminated, KeyboardInterrupt)):
            return
        self.previous(unraisable)


def _restore_signals(previous: dict) -> None:
    """Put back the handlers ``main`` found (a caller running ``main`` in its own process keeps its own)."""
    outputs.clear_stop()
    if threading.current_thread() is threading.main_thread():
        for signum, handler in previous.items():
            if handler is not None:
                signal.signal(signum, handler)
        if isinstance(sys.unraisablehook, _QuietStops):
            sys.unraisablehook = sys.unraisablehook.previous




def describe_failure(exc: BaseException, args=None) -> tuple[int, str]:
    """``(exit code, one-line message)`` for an exception that ended a subcommand."""
    if isinstance(exc, (ActintrackError, NumericalError)):
        from .commands._options import as_flags  # the library names Python parameters, a user typed flags

        return exc.exit_code, as_flags(str(exc), getattr(exc, "parameter", None))
    if isinstance(exc, KeyboardInterrupt):
        return 130, "interrupted (SIGINT); outputs of an earlier run are left as they were"
    if isinstance(exc, Terminated):
        return 143, "terminated (SIGTERM); outputs of an earlier run are left as they were"
    if isinstance(exc, OSError):
        what, advice = os_error_text(exc)
        where = exc.filename if exc.filename is not None else getattr(args, "out", None)
        where = f"{where}: " if where is not None else ""
        if exc.filename2 is not None:
            where = f"{exc.filename} -> {exc.filename2}: "
        from .commands._options import as_flags

        return 2, f"{where}{what}; {as_flags(advice, 'out')}"
    if isinstance(exc, MemoryError):
        return INTERNAL_ERROR, "out of memory; process fewer frames (--frames) or a smaller problem"
    return INTERNAL_ERROR, (f"internal error: {type(exc).__name__}: {exc} (rerun with --debug for the "
                            "traceback and report it)")


def _forget_interrupt() -> None:
    """Clear CPython's note of an interrupt that escaped an ``exec()`` of a string.

    An interrupt that leaves ``exec(text)`` (dataclasses and namedtuples build their
    methods that way, so an import can be where it lands) sets a flag that makes
    ``python -m`` kill itself with SIGINT at exit (exit status -2), although the
    interrupt was handled here. Every ``exec`` of a string clears it first, and one
    that succeeds leaves it clear.
    """
    exec("pass")  # noqa: S102 -- a constant string: resets the flag, runs nothing


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 0
    previous_handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    _install_sigterm()
    try:
        return _run_guarded(args)
    finally:
        _restore_signals(previous_handlers)


def _run_guarded(args) -> int:
    """Run the subcommand; every failure becomes one line on stderr and an exit code."""
    if not args.debug:
        # numpy's "divide by zero" and "invalid value" notes on NaN rows say nothing to a user (the
        # tables mark those rows); they would bury the one line that matters. --debug shows them.
        warnings.simplefilter("ignore", RuntimeWarning)
    try:
        code = int(args._run(args) or 0)
        outputs.raise_if_stopped()  # sweep and batch publish task by task: a swallowed signal ends here
        return code
    except SystemExit:
        raise
    except BaseException as exc:  # noqa: BLE001 -- every failure becomes one line and an exit code
        with contextlib.suppress(BaseException):
            outputs.abort_all()  # a staging folder whose owner never reached its own cleanup
        code, message = describe_failure(exc, args)
        if isinstance(exc, KeyboardInterrupt):
            _forget_interrupt()
        if args.debug:
            traceback.print_exc()
        message = " ".join(message.split())  # one line, whatever the message held
        print(f"actintrack {args._name}: error: {message}", file=sys.stderr)
        return code


if __name__ == "__main__":
    raise SystemExit(main())
