"""The ``nn2mip`` command line. Each subcommand lives in ``nn2mip/commands/<name>.py``
with ``add_parser(subparsers)`` (which sets ``func``) and is imported only when used,
so ``nn2mip --help`` stays fast."""

from __future__ import annotations

import argparse
import importlib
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="nn2mip", description=__doc__.split("\n")[0])
    from nn2mip import __version__
    parser.add_argument("--version", action="version", version=f"nn2mip {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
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
    try:
        return int(args.func(args) or 0)
    except (Nn2mipError, FileExistsError, FileNotFoundError) as exc:
        print(f"nn2mip {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
