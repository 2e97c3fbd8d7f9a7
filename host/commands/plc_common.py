"""What every `flexsort plc` action (and `serve`) shares: the URL forms, the one-line notes, and
the one error path and exit status (README "Exit status"): a PLC that cannot be reached or
refuses, a download that cannot go on, or a plan that did not fire as planned is one line on
stderr (each such plan named by id, one summary line per fate) and exit 1; usage and
configuration errors are raised as UsageError / ConfigError (exit 2, by `flexsort`'s main)."""
from __future__ import annotations

import argparse
import functools
import sys
from typing import Callable

from foundation.config import Config
from foundation.errors import Failure, UsageError
from host.commands.args import add_config_args
from host.download import Downloader, DownloadError
from host.fates import Fates
from host.transport import PlcUrl, TransportError, UrlError, parse_url

URLS = ("s7://HOST[:PORT]?rack=0&slot=1&db=N, modbus+tcp://HOST[:PORT]?unit=1&base=0, "
        "modbus+rtu://DEVICE?baud=115200&unit=1&base=0")

Say = Callable[[str], None]


def add_action(psub: argparse._SubParsersAction, name: str, run: Callable[[argparse.Namespace], int], *,
               help: str, description: str, epilog: str) -> argparse.ArgumentParser:
    """The parser of one action, with the config options every action takes."""
    p = psub.add_parser(name, help=help, description=description, epilog=epilog)
    add_config_args(p)
    p.set_defaults(func=run)
    return p


def note(command: str) -> Say:
    def emit(msg: str) -> None:
        print(f"flexsort: {command}: {msg}", file=sys.stderr, flush=True)

    return emit


def plc_url(text: str, cfg: Config, option: str = "--plc") -> PlcUrl:
    """The URL of `option`, or a UsageError naming it."""
    try:
        return parse_url(text, cfg.plc.db_number)
    except UrlError as e:
        raise UsageError(f"{option}: {e}") from None


class CommandFailed(Failure):
    """A runtime failure of a command that is not the PLC's (e.g. a port to listen on): exit 1."""


class Session:
    """One run of an action: its notes, and the downloader whose plans' fates decide the exit."""

    def __init__(self, command: str) -> None:
        self.command = command
        self.say = note(command)
        self.dl: Downloader | None = None
        self.every_plan_logged = False  # each published plan must have its record by the end

    def downloader(self, dl: Downloader, every_plan_logged: bool) -> Downloader:
        self.dl, self.every_plan_logged = dl, every_plan_logged
        return dl

    def finish(self, status: int, failed: bool) -> int:
        """The summary lines and the exit status (1 when anything did not fire as planned)."""
        if self.dl is None:
            return status
        fates: Fates = self.dl.fates
        if self.every_plan_logged or failed:
            left = self.dl.unresolved()
            if left:
                fates.unresolved(left)
        for line in fates.lines():
            self.say(line)
        return status if fates.ok else max(status, 1)


def action(command: str) -> Callable[[Callable[[argparse.Namespace, Session], int]],
                                     Callable[[argparse.Namespace], int]]:
    """The one error path of the PLC commands (see the module docstring)."""

    def wrap(fn: Callable[[argparse.Namespace, Session], int]) -> Callable[[argparse.Namespace], int]:
        @functools.wraps(fn)
        def run(args: argparse.Namespace) -> int:
            session = Session(command)
            try:
                status = fn(args, session)
            except (DownloadError, TransportError, CommandFailed) as e:
                session.say(str(e))
                return session.finish(1, failed=True)
            return session.finish(status, failed=False)

        return run

    return wrap
