"""The package layout of docs/design.md §2: top-level passes/ and frontends/ are installed as
nn2mip.passes / nn2mip.frontends, and nothing imports the bare top-level names (which
would create a second module copy with a second registry)."""

import re
import subprocess
import sys
from pathlib import Path

import nn2mip.frontends
import nn2mip.passes

ROOT = Path(__file__).resolve().parents[1]
BARE_IMPORT = re.compile(r"^\s*(from|import)\s+(passes|frontends)(\s|\.|$)", re.M)


def test_subpackages_map_to_top_level_folders():
    assert Path(nn2mip.passes.__file__).resolve().parent == ROOT / "passes"
    assert Path(nn2mip.frontends.__file__).resolve().parent == ROOT / "frontends"


def test_no_bare_imports_of_passes_or_frontends():
    offenders = []
    for folder in ("nn2mip", "passes", "frontends", "tests", "examples", "bench"):
        for f in (ROOT / folder).rglob("*.py"):
            if BARE_IMPORT.search(f.read_text()):
                offenders.append(str(f.relative_to(ROOT)))
    assert not offenders, f"bare `import passes`/`import frontends` in {offenders}; use nn2mip.passes"


def test_cli_entry_point_runs():
    out = subprocess.run([sys.executable, "-m", "nn2mip.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "export" in out.stdout and "demo" in out.stdout


def test_every_package_folder_is_listed_in_pyproject():
    """pyproject lists its packages explicitly (the passes/ and frontends/ mapping needs it), so a new
    subpackage left out of the list would be missing from a non-editable install."""
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(("nn2mip", *p.parent.relative_to(ROOT / "nn2mip").parts)).rstrip(".")
             for p in (ROOT / "nn2mip").rglob("__init__.py")}
    assert found - listed == set(), f"add {sorted(found - listed)} to [tool.setuptools] packages in pyproject.toml"


def test_committed_results_stay_within_their_size_budget():
    """results/ holds summaries and figures, at most 5 MB in all; per-step logs go to runs/."""
    try:
        files = subprocess.run(["git", "ls-files", "results"], cwd=ROOT, capture_output=True, text=True,
                               check=True).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        files = [str(p.relative_to(ROOT)) for p in (ROOT / "results").rglob("*") if p.is_file()]
    total = sum((ROOT / f).stat().st_size for f in files if (ROOT / f).exists())
    assert total <= 5_000_000, f"results/ holds {total / 1e6:.2f} MB; keep it within 5 MB"
