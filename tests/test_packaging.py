"""What a fresh checkout and an install rely on: the plain `pytest` command collects, every
third-party import is a declared dependency, and no test reads outside the repo or skips on an
import error."""
import ast
import re
import subprocess
import sys
from importlib.metadata import packages_distributions
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    from pip._vendor import tomli as tomllib

REPO = Path(__file__).resolve().parent.parent


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _imported_modules(folders):
    """Top-level names of every absolute import (function-level ones too) under the folders."""
    found = {}
    for folder in folders:
        for f in sorted((REPO / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(f.read_text(), str(f))):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for n in names:
                    found.setdefault(n.split(".")[0], f.relative_to(REPO))
    return found


def test_every_third_party_import_is_declared():
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    declared = {_norm(re.split(r"[<>=!~\[; ]", d, 1)[0]) for d in project["dependencies"]}
    dists = packages_distributions()
    missing = []
    for mod, where in sorted(_imported_modules(["dsdepth", "dsviz", "apps"]).items()):
        if mod in sys.stdlib_module_names or mod in ("dsdepth", "dsviz"):
            continue
        owners = {_norm(d) for d in dists.get(mod, [])}
        assert owners, f"{mod} (imported in {where}) belongs to no installed distribution"
        if not owners & declared:
            missing.append(f"{mod} ({'/'.join(sorted(owners))}, imported in {where})")
    assert missing == [], f"imported but not in pyproject dependencies: {missing}"


def test_dsdepth_imports_no_viewer():
    viewers = {"dsviz", "rerun", "viser", "gradio", "plotly", "trimesh"}
    assert viewers & set(_imported_modules(["dsdepth"])) == set()


def test_tests_read_only_the_repo_and_never_skip_on_imports():
    bad = []
    for f in sorted((REPO / "tests").glob("*.py")):
        text = f.read_text()
        for pattern in (r"importorskip\(", r"\.\./shared", r"parents\[2\]", r"['\"]shared['\"]\s*/"):
            if re.search(pattern, text) and f.name != Path(__file__).name:
                bad.append(f"{f.name}: {pattern}")
    assert bad == [], bad


def test_plain_pytest_collects():
    """`pytest` (no `python -m`, so the checkout is not on sys.path first) collects every test file."""
    r = subprocess.run([sys.executable, "-P", "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider"],
                       cwd=REPO, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    # `-q` twice (addopts has one): "tests/test_x.py: N" per file; once: node ids "tests/test_x.py::name"
    collected = {re.split(r"::|: ", ln)[0] for ln in r.stdout.splitlines() if ln.startswith("tests/")}
    files = {f"tests/{f.name}" for f in (REPO / "tests").glob("test_*.py")}
    assert files <= collected, files - collected
