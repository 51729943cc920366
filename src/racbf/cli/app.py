"""The ``racbf`` command line (typer) and its one error boundary.

Each command group lives in ``racbf/cli/<name>.py`` and exposes ``register(app)``; the modules
only parse options, call a pipeline (:mod:`racbf.pipelines`) and print. Heavy imports happen
inside the commands so ``racbf --help`` stays fast.

:func:`main` maps every failure to one line on stderr and an exit status, never a traceback:
bad input (:class:`~racbf.errors.RacbfError`), usage errors, a command that needs PyTorch where
it is not installed (``racbf train needs PyTorch: pip install 'racbf[learn]'``: the filter and
an exported γ do not need it), configuration errors and OS errors
(a read-only or full disk) exit 1, the line's control characters escaped (a path with a
newline in it); Ctrl-C exits 130 and SIGTERM 143, saying what was
interrupted (outputs are staged, so an interrupted run leaves ``--out`` as it was).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import unicodedata
from collections.abc import Sequence
from types import FrameType

import typer

from racbf.arrays import NEEDS_TORCH, missing_torch
from racbf.errors import RacbfError

app = typer.Typer(
    name="racbf",
    help="Responsibility-aware control barrier functions for driving.\n\n"
    "Data, learning γ, the safety filter, closed-loop evaluation and forensics.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


class Terminated(BaseException):
    """Raised in the main thread on SIGTERM (a BaseException, so no ``except Exception`` in a
    library swallows it)."""


def _register_all() -> None:
    from racbf.cli import data, demo, evaluate, export, forensics, info, learn, view

    for module in (info, data, learn, evaluate, forensics, demo, export, view):
        module.register(app)


_register_all()


def _on_sigterm(signum: int, frame: FrameType | None) -> None:
    """Raise :class:`Terminated` (SIGTERM) or KeyboardInterrupt (SIGINT) in the main thread.
    Python code called back from C through ctypes (llvmlite, while numba compiles) drops
    exceptions, so a signal that lands there is sent again 0.2 s later instead (a Ctrl-C
    that landed there was lost and the run went on to finish with exit 0)."""
    if _in_llvmlite(frame):
        timer = threading.Timer(0.2, os.kill, (os.getpid(), signum))
        timer.daemon = True
        timer.start()
        return
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise Terminated()


def _caused_by(err: BaseException, kind: type[BaseException]) -> bool:
    """Whether ``err`` was raised from (or while handling) an exception of type ``kind``."""
    seen: set[int] = set()
    cause: BaseException | None = err
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, kind):
            return True
        seen.add(id(cause))
        cause = cause.__cause__ or cause.__context__
    return False


def _in_llvmlite(frame: FrameType | None) -> bool:
    while frame is not None:
        if "llvmlite" in frame.f_code.co_filename:
            return True
        frame = frame.f_back
    return False


def _usage_classes() -> tuple[type[BaseException], ...]:
    """click's usage-error base classes: typer's vendored copy and the click package."""
    classes: list[type[BaseException]] = []
    for module in ("typer._click.exceptions", "click.exceptions"):
        try:
            mod = __import__(module, fromlist=["ClickException"])
        except ImportError:
            continue
        classes.append(mod.ClickException)
    return tuple(classes)


def _abort_classes() -> tuple[type[BaseException], ...]:
    classes: list[type[BaseException]] = [typer.Abort]
    try:
        import click

        classes.append(click.exceptions.Abort)
    except ImportError:
        pass
    return tuple(classes)


def _config_errors() -> tuple[type[BaseException], ...]:
    """Library configuration errors that describe the user's options (Lightning's)."""
    classes: list[type[BaseException]] = []
    for module, name in (
        ("lightning.fabric.utilities.exceptions", "MisconfigurationException"),
        ("lightning.pytorch.utilities.exceptions", "MisconfigurationException"),
    ):
        mod = sys.modules.get(module)
        if mod is not None and hasattr(mod, name):
            classes.append(getattr(mod, name))
    return tuple(classes)


def _kept(command: str) -> str:
    """What an interrupted ``command`` leaves behind."""
    if command == "racbf train":
        return "--out keeps its config and last checkpoint (continue with --resume)"
    if command == "racbf data prepare":
        return (
            "--out was left as it was; the recordings done are kept beside it (run the same "
            "command again to resume)"
        )
    return "--out was left as it was before the run"


def _one_line(message: str) -> str:
    """``message`` with its control characters and line separators escaped as in ``repr``
    (a path with a newline in it stays on one line: ``a\\nb``)."""
    return "".join(
        ch.encode("unicode_escape", "backslashreplace").decode("ascii")
        if unicodedata.category(ch) in ("Cc", "Zl", "Zp", "Cs")
        else ch
        for ch in message
    )


def _fail(message: str, code: int) -> None:
    print(f"racbf: {_one_line(message)}", file=sys.stderr)
    sys.exit(code)


def _stopped(message: str, code: int) -> None:
    """:func:`_fail` for a run ended by a signal. Where this process drives Ray, it ends
    without the interpreter's teardown: after an interrupted ``ray.wait`` Ray's core worker can
    crash there (exit −11 or −6 instead of ``code``). Every ``finally`` and context manager has
    run by now, and the reaper ends the local cluster (:mod:`racbf.data.parallel`)."""
    ray = sys.modules.get("ray")
    if ray is None or not getattr(ray, "is_initialized", lambda: False)():
        _fail(message, code)
    print(f"racbf: {_one_line(message)}", file=sys.stderr)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _command(argv: Sequence[str]) -> str:
    """``racbf <command> [<subcommand>]`` as typed (the words before the first option)."""
    words: list[str] = []
    for arg in argv:
        if arg.startswith("-") or len(words) == 2:
            break
        words.append(arg)
    groups = {"data", "plot"}
    known = {c.name for c in app.registered_commands} | groups
    if not words or words[0] not in known:
        return "racbf"
    return "racbf " + " ".join(words if words[0] in groups else words[:1])


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point: run the app behind the error boundary (module docstring)."""
    args = list(sys.argv[1:] if argv is None else argv)
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    previous_int = signal.signal(signal.SIGINT, _on_sigterm)
    try:
        code = app(args=args, prog_name="racbf", standalone_mode=False)
    except RacbfError as err:
        _fail(f"error: {err}", 1)
    except Terminated:
        _stopped(f"{_command(args)} terminated (SIGTERM); {_kept(_command(args))}", 143)
    except (KeyboardInterrupt,) + _abort_classes():
        _stopped(f"{_command(args)} interrupted (Ctrl-C); {_kept(_command(args))}", 130)
    except typer.Exit as err:
        sys.exit(err.exit_code)
    except _usage_classes() as err:
        message = " ".join(err.format_message().split())  # type: ignore[attr-defined]
        _fail(f"error: {message} (see `{_command(args)} --help`)", 1)
    except OSError as err:
        where = f"{err.filename}: " if err.filename else ""
        _fail(f"error: {where}{err.strerror or err}", 1)
    except SystemExit as err:
        if err.code is None and err.__class__.__name__ == "SIGTERMException":
            _fail(f"{_command(args)} terminated (SIGTERM); {_kept(_command(args))}", 143)
        raise
    except ImportError as err:
        if missing_torch(err):
            _fail(f"error: {_command(args)} {NEEDS_TORCH}", 1)
        raise
    except Exception as err:
        # a signal that lands inside a C extension's call (Ray's ray.wait checks signals
        # there) comes back as that extension's error, caused by the handler's exception
        if _caused_by(err, Terminated):
            _stopped(f"{_command(args)} terminated (SIGTERM); {_kept(_command(args))}", 143)
        if _caused_by(err, KeyboardInterrupt):
            _stopped(f"{_command(args)} interrupted (Ctrl-C); {_kept(_command(args))}", 130)
        if isinstance(err, _config_errors()):
            _fail(f"error: {' '.join(str(err).split())}", 1)
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGINT, previous_int)
    if code == 130:  # typer turns Ctrl-C into a return value when not standalone
        _fail(f"{_command(args)} interrupted (Ctrl-C); {_kept(_command(args))}", 130)
    if isinstance(code, int) and code != 0:
        sys.exit(code)


if __name__ == "__main__":
    main()
