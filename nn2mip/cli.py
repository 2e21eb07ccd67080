"""The ``nn2mip`` command line. Each subcommand lives in ``nn2mip/commands/<name>.py``
with ``add_parser(subparsers)`` (which sets ``func``) and is imported only when used;
the modules import torch, the tasks and the solvers inside their ``run`` functions, so
``nn2mip --help`` and ``nn2mip COMMAND --help`` stay fast (tests/commands/test_help.py)."""

from __future__ import annotations

import argparse
import copy
import functools
import importlib
import logging
import os
import re
import sys
import textwrap

from nn2mip.errors import Nn2mipError

DESCRIPTION = """\
nn2mip compiles a neural network dynamics model (a sparsified ReLU MLP trained on a task's
simulation) into a mixed-integer program (MIP), and plans with it: model-predictive control
whose plans are optimal for the learned model over a horizon, beside the sampling (MPPI, CEM)
and gradient planners on the same model.

The commands, in pipeline order:
  collect -> train -> sparsify -> export / inspect -> control
  (demo runs them all, end to end, on a small pushing task)

verify certifies a classifier (ONNX or torch) over epsilon-balls around inputs."""

EPILOG = """\
a typical run (the spectrum's files are listed in runs/push/spectrum.json):
  nn2mip collect push_t -o data/push_t.npz
  nn2mip train data/push_t.npz -o runs/full.pt
  nn2mip sparsify data/push_t.npz --model runs/full.pt -o runs/push/
  nn2mip inspect runs/push/model_01_relu36.pt
  nn2mip export runs/push/model_01_relu36.pt --horizon 5 -o plan.mps
  nn2mip control push_t --model runs/push/model_01_relu36.pt -o log.json

'nn2mip COMMAND --help' lists a command's options and their defaults."""

# name -> one-line help, in pipeline order; the module nn2mip.commands.<name> implements it
COMMANDS = {
    "collect": "collect random-interaction transitions from a task into an .npz dataset",
    "train": "train a dynamics model on a dataset",
    "sparsify": "sparsify a model in rounds into a spectrum of ever fewer ReLUs",
    "export": "compile a model into a horizon-unrolled MIP and write it as .mps or .lp",
    "inspect": "show a model's dimensions and its IR before and after each pass",
    "control": "run closed-loop MPC episodes with the MIP and other planners",
    "demo": "run the whole pipeline end to end on the embedded CBC solver",
    "verify": "certify a classifier's predictions over epsilon-balls (a MIP each)",
}


class HelpFormatter(argparse.HelpFormatter):
    """Descriptions are wrapped paragraph by paragraph, and paragraphs with indented lines (lists,
    examples) kept as written; every option's help ends with its default unless the help already
    speaks of it, or there is none worth showing (None, a flag, an empty list)."""

    def _fill_text(self, text, width, indent):
        paragraphs = []
        for para in text.strip("\n").split("\n\n"):
            lines = para.splitlines()
            if any(line.startswith(" ") for line in lines):
                paragraphs.append("\n".join(indent + line for line in lines))
            else:
                paragraphs.append(textwrap.fill(" ".join(line.strip() for line in lines), width,
                                                initial_indent=indent, subsequent_indent=indent))
        return "\n\n".join(paragraphs)

    @staticmethod
    def _default_text(action):
        d = action.default
        if (d is None or d is argparse.SUPPRESS or isinstance(d, bool) or d == []
                or (not action.option_strings and action.nargs not in ("?", "*"))):
            return None
        shown = ",".join(map(str, d)) if isinstance(d, (list, tuple)) else str(d)
        return shown.replace("%", "%%")  # help strings are %-formatted

    def _get_help_string(self, action):
        text = action.help or ""
        shown = self._default_text(action)
        if shown is None or "default" in text.lower():
            return text
        return f"{text} (default: {shown})".strip()

    def _format_action(self, action):
        if not action.help and self._default_text(action) is not None:  # argparse skips an empty help
            action = copy.copy(action)
            action.help = f"(default: {self._default_text(action)})"
        return super()._format_action(action)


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
    parser = Parser(prog="nn2mip", description=DESCRIPTION, epilog=EPILOG, formatter_class=HelpFormatter)
    from nn2mip import __version__
    parser.add_argument("--version", action="version", version=f"nn2mip {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND",
                                parser_class=functools.partial(Parser, formatter_class=HelpFormatter))
    argv = sys.argv[1:]
    wanted = next((a for a in argv if not a.startswith("-")), None)
    for name, help_ in COMMANDS.items():
        if name == wanted:
            importlib.import_module(f"nn2mip.commands.{name}").add_parser(sub)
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
    except BrokenPipeError:
        # the reader of stdout went away (`nn2mip inspect m.pt | head`): stop quietly, as cat does;
        # stdout is pointed at devnull so Python's flush at exit does not raise a second time
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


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
