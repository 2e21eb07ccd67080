"""The help texts: a user's description in pipeline order, no reST markup, every option's default
shown, and ``--help`` that imports neither torch nor the tasks."""

import argparse
import functools
import importlib
import json
import subprocess
import sys

import pytest

from nn2mip import cli

# in one fresh interpreter: every `nn2mip [COMMAND] --help`, then which heavy modules got imported
HELP_SCRIPT = """
import contextlib, io, json, sys
from nn2mip import cli
texts = {}
for name in [None, *cli.COMMANDS]:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        try:
            cli.main([name, "--help"] if name else ["--help"])
        except SystemExit as exc:
            assert exc.code == 0, (name, exc.code)
    texts[name or ""] = buf.getvalue()
heavy = sorted(m for m in sys.modules if m.split(".")[0] in ("torch", "mip", "highspy", "gymnasium", "pymunk",
                                                            "mujoco", "matplotlib", "sklearn", "scipy"))
print(json.dumps({"texts": texts, "heavy": heavy}))
"""


@pytest.fixture(scope="module")
def helps():
    res = subprocess.run([sys.executable, "-c", HELP_SCRIPT], capture_output=True, text=True, timeout=300,
                         env={**__import__("os").environ, "COLUMNS": "100"})
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


def test_help_imports_no_torch_and_no_solver(helps):
    heavy = helps["heavy"]
    # collect --help lists the tasks from nn2mip.envs, which imports gymnasium and pymunk (not torch)
    assert not [m for m in heavy if m.split(".")[0] in ("torch", "mip", "highspy", "mujoco", "matplotlib")], heavy


def test_control_help_alone_does_not_import_torch():
    res = subprocess.run([sys.executable, "-X", "importtime", "-m", "nn2mip.cli", "control", "--help"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "--planner" in res.stdout
    imported = [line.rsplit("|", 1)[-1].strip() for line in res.stderr.splitlines() if line.startswith("import time:")]
    assert "nn2mip.cli" in imported or "nn2mip" in imported  # -X importtime did report
    assert not [m for m in imported if m.split(".")[0] == "torch"]


def test_top_level_help_describes_the_pipeline(helps):
    text = helps["texts"][""]
    assert "mixed-integer program" in text and "collect -> train -> sparsify -> export / inspect -> control\n" in text
    listed = [line.split()[0] for line in text.splitlines() if line.startswith("    ") and line.split()]
    assert [c for c in listed if c in cli.COMMANDS] == ["collect", "train", "sparsify", "export", "inspect",
                                                         "control", "demo",
                                                         "verify"]
    assert "Each subcommand lives" not in text  # the developer docstring is not the description


@pytest.mark.parametrize("name", ["", *cli.COMMANDS])
def test_help_has_no_rest_markup(helps, name):
    text = helps["texts"][name]
    assert "usage: nn2mip" in text
    for markup in ("`", ":class:", ":func:", ":mod:", ":meth:"):
        assert markup not in text, f"{name or 'nn2mip'} --help shows {markup!r}:\n{text}"


def _subparser(name):
    sub = argparse.ArgumentParser(prog="nn2mip").add_subparsers(
        parser_class=functools.partial(argparse.ArgumentParser, formatter_class=cli.HelpFormatter))
    importlib.import_module(f"nn2mip.commands.{name}").add_parser(sub)
    return sub.choices[name]


@pytest.mark.parametrize("name", list(cli.COMMANDS))
def test_every_option_shows_its_default(name):
    parser = _subparser(name)
    missing = []
    for action in parser._actions:
        d = action.default
        if not action.option_strings or d is None or d is argparse.SUPPRESS or isinstance(d, bool) or d == []:
            continue
        formatter = parser._get_formatter()
        formatter.add_argument(action)  # renders the option alone, as --help does
        if "default" not in formatter.format_help().lower():
            missing.append(action.option_strings[-1])
    assert not missing, f"nn2mip {name}: options whose help hides the default: {missing}"


def test_help_formatter_appends_defaults_once():
    p = argparse.ArgumentParser(formatter_class=cli.HelpFormatter)
    p.add_argument("--a", type=int, default=3, help="a number")
    p.add_argument("--b", default=[1, 2], help="widths")
    p.add_argument("--c", default=5, help="five (default 5, the paper's)")
    p.add_argument("--d", action="store_true", help="a flag")
    p.add_argument("--e", default=None, help="optional")
    p.add_argument("--f", default="10%", help="percent")
    p.add_argument("--g", type=int, default=7)
    fmt = p._get_formatter()
    helps = {a.dest: fmt._get_help_string(a) for a in p._actions}
    assert helps["a"] == "a number (default: 3)" and helps["b"] == "widths (default: 1,2)"
    assert helps["c"] == "five (default 5, the paper's)" and helps["d"] == "a flag" and helps["e"] == "optional"
    text = p.format_help()
    assert "(default: 10%)" in text and text.count("default") == 5  # once each: a, b, c (its own words), f, g
    assert [line.split() for line in text.splitlines() if "--g" in line][-1] == ["--g", "G", "(default:", "7)"]


def test_control_planner_names_match_the_factory():
    from nn2mip.commands import control
    from nn2mip.control import factory

    assert control.PLANNER_NAMES == factory.PLANNER_NAMES
