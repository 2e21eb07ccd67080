"""The import graph: no cycles, not even through imports inside functions, and every compiler
module imports first in a fresh interpreter (no module works only because another one was
imported before it)."""

import ast
import subprocess
import sys
from pathlib import Path

import networkx as nx

ROOT = Path(__file__).resolve().parents[1]
# the installed package names of the source folders (pyproject's package-dir)
FOLDERS = {"nn2mip": ROOT / "nn2mip", "nn2mip.passes": ROOT / "passes", "nn2mip.frontends": ROOT / "frontends"}
# the compiler, from the frontends to the solvers: imported one by one in a fresh interpreter
COMPILER = ("nn2mip.errors", "nn2mip.ir", "nn2mip.registry", "nn2mip.pipeline", "nn2mip.lowering", "nn2mip.emit",
            "nn2mip.fileio", "nn2mip.checkpoint")
COMPILER_PACKAGES = ("nn2mip.frontends", "nn2mip.passes", "nn2mip.models", "nn2mip.program", "nn2mip.solvers")


def modules() -> dict:
    """Module name -> source file of every module of the package."""
    out = {}
    for pkg, folder in FOLDERS.items():
        for f in folder.rglob("*.py"):
            parts = list(f.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([pkg, *parts])] = f
    return out


def import_graph(mods: dict) -> nx.DiGraph:
    """Edges ``a -> b``: module ``a`` imports nn2mip module ``b`` anywhere in its source (at
    the top or inside a function). Imports of a module's own parent packages are left out:
    Python has imported those before the module itself."""
    graph = nx.DiGraph()
    graph.add_nodes_from(mods)
    for name, path in mods.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[:len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([node.module] if node.module else []))
                targets = [base] + [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            for target in targets:
                while target and target not in mods:  # ``from nn2mip.x import name``: the module nn2mip.x
                    target = target.rpartition(".")[0]
                if target and target != name and not name.startswith(target + "."):
                    graph.add_edge(name, target)
    return graph


def test_the_import_graph_has_no_cycles():
    graph = import_graph(modules())
    cycles = sorted(nx.simple_cycles(graph), key=len)
    assert not cycles, "import cycles (imports inside functions count): " + "; ".join(
        " -> ".join([*c, c[0]]) for c in cycles[:5])


def test_the_graph_sees_imports_inside_functions(tmp_path):
    """The check above would catch the cycle a function-local import hides."""
    (tmp_path / "a.py").write_text("import nn2mip.b\n")
    (tmp_path / "b.py").write_text("def f():\n    from nn2mip import a\n    return a\n")
    graph = import_graph({"nn2mip.a": tmp_path / "a.py", "nn2mip.b": tmp_path / "b.py"})
    assert [sorted(c) for c in nx.simple_cycles(graph)] == [["nn2mip.a", "nn2mip.b"]]


def test_every_compiler_module_imports_first():
    names = sorted(n for n in modules() if n in COMPILER or n.startswith(COMPILER_PACKAGES))
    assert "nn2mip.program.horizon" in names and "nn2mip.solvers.gurobi" in names
    # one interpreter, nn2mip forgotten before each import: as fresh as a new process for
    # nn2mip's own modules, without paying torch's start-up once per module
    code = ("import importlib, sys\n"
            "for name in sys.argv[1:]:\n"
            "    for key in [k for k in sys.modules if k == 'nn2mip' or k.startswith('nn2mip.')]:\n"
            "        del sys.modules[key]\n"
            "    try:\n"
            "        importlib.import_module(name)\n"
            "    except Exception as exc:\n"
            "        print(f'{name}: {type(exc).__name__}: {exc}')\n")
    out = subprocess.run([sys.executable, "-c", code, *names], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout == "", out.stdout
