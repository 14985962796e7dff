"""Bad input to a CLI: one line naming the problem and exit code 2, not a traceback."""

from __future__ import annotations

import argparse
import contextlib
import sys
import zipfile
from collections.abc import Iterator

# What bad paths, files and values raise (with CheckpointError); anything else is a bug and keeps its
# traceback. CheckpointError is looked up when an error is caught: importing it here would load torch
# for every CLI's --help.
USER_ERRORS = (FileNotFoundError, NotADirectoryError, IsADirectoryError, zipfile.BadZipFile, EOFError,
               ValueError)  # fmt: skip


def _is_user_error(e: BaseException) -> bool:
    if isinstance(e, USER_ERRORS):
        return True
    ckpt = sys.modules.get("fast_warp.training.checkpoint")  # not loaded: nothing can have raised one
    return ckpt is not None and isinstance(e, ckpt.CheckpointError)


class Refused(SystemExit):
    """Exit code 2 (argparse's for bad input) whose ``str`` is the message, already printed to stderr."""

    def __init__(self, message: str) -> None:
        super().__init__(2)
        self.message = message

    def __str__(self) -> str:
        return self.message


def fail(prog: str, message: str) -> None:
    """Print ``prog: error: message`` and exit 2 (``Refused``, whose ``str`` is the message)."""
    print(f"{prog}: error: {message}", file=sys.stderr)
    raise Refused(message)


@contextlib.contextmanager
def user_errors(prog: str) -> Iterator[None]:
    """Turn ``USER_ERRORS`` raised inside (input checks, loading) into ``fail``."""
    try:
        yield
    except Exception as e:
        if not _is_user_error(e):
            raise
        fail(prog, str(e) or type(e).__name__)


def deprecated_alias(new: str) -> type[argparse.Action]:
    """argparse action for an old flag spelling: stores like ``new`` and says to use ``new``."""

    class _Alias(argparse._StoreAction):
        def __call__(self, parser, namespace, values, option_string=None) -> None:
            print(f"{parser.prog}: note: {option_string} is deprecated; use {new}", file=sys.stderr)
            setattr(namespace, self.dest, values)

    return _Alias
