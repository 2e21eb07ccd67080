"""The ``nn2mip`` command line. Each subcommand lives in ``nn2mip/commands/<name>.py``
with ``add_parser(subparsers)`` (which sets ``func``) and is imported only when used,
so ``nn2mip --help`` stays fast."""

from __future__ import annotations

import argparse
import importlib
import logging
import re
import sys

from nn2mip.errors import Nn2mipError

# name -> one-line help; the module nn2mip.commands.<name> implements it
COMMANDS = {
    "demo": "run the main job end to end on the embedded CBC solver",
    "export": "compile a model file into a horizon-unrolled MIP and write it as .mps or .lp",
    "inspect": "show a model's IR before and after each pass",
    "collect": "collect random-interaction transitions from a task into an .npz dataset",
    "train": "train a dynamics model on a dataset",
    "sparsify": "sparsify a dynamics model in rounds into a spectrum of models",
    "control": "run closed-loop MPC episodes with a planner",
}


# values such as "-1,1" or "-0.5,2" or "-1e3" (comma lists of numbers): argparse takes only "-1" and
# "-.5" for negative numbers and would read "-1,1" as an unknown option
NEGATIVE_VALUE = re.compile(r"^-(\d|\.\d|inf\b)[\w.+\-,]*$", re.IGNORECASE)


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose options accept negative comma lists (``--state-bounds -1,1``)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_VALUE

    def error(self, message: str):
        """One line on stderr, exit code 2 (argparse's default also prints the whole usage)."""
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="nn2mip", description=__doc__.split("\n")[0])
    from nn2mip import __version__
    parser.add_argument("--version", action="version", version=f"nn2mip {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    argv = sys.argv[1:]
    wanted = next((a for a in argv if not a.startswith("-")), None)
    for name, help_ in COMMANDS.items():
        if name == wanted:
            try:
                mod = importlib.import_module(f"nn2mip.commands.{name}")
            except ModuleNotFoundError as exc:
                if exc.name != f"nn2mip.commands.{name}":
                    raise
                sub.add_parser(name, help=help_ + " (not available in this version)")
                continue
            mod.add_parser(sub)
        else:
            sub.add_parser(name, help=help_, add_help=False)
    return parser


def main(argv=None) -> int:
    if argv is not None:
        sys.argv = [sys.argv[0], *argv]
    parser = build_parser()
    args = parser.parse_args(sys.argv[1:])
    if not getattr(args, "func", None):
        parser.print_help()
        return 0 if args.command is None else 2
    _announce_on_console()
    try:
        return int(args.func(args) or 0)
    except (Nn2mipError, FileExistsError, FileNotFoundError, IsADirectoryError, NotADirectoryError,
            PermissionError) as exc:
        print(f"nn2mip {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def _announce_on_console() -> None:
    """Notes nn2mip logs for the user (e.g. "created folder runs/x") go to stderr as plain lines."""
    log = logging.getLogger("nn2mip")
    if not any(isinstance(h, _StderrHandler) for h in log.handlers):
        handler = _StderrHandler()
        handler.setFormatter(logging.Formatter("nn2mip: %(message)s"))
        log.addHandler(handler)
    log.setLevel(logging.INFO)


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is when a message comes (tests capture it)."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value):
        pass


if __name__ == "__main__":
    sys.exit(main())
