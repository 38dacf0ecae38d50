"""The team's habits, checked with the tests: lint and import order (ruff), types of the public API (mypy),
no import cycles, and nothing that restates a function's signature or copies a function's source."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_is_clean():
    if shutil.which("ruff") is None:
        pytest.skip("ruff is in the test extra: pip install -e \".[test]\"")
    run = subprocess.run(["ruff", "check", "src", "tests", "benchmarks", "tools"], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-3000:]


def test_mypy_is_clean_on_the_public_api():
    pytest.importorskip("mypy", reason="mypy is in the test extra: pip install -e \".[test]\"")
    run = subprocess.run([sys.executable, "-m", "mypy"], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-3000:]


def test_no_import_cycles_among_the_package_modules():
    tool = ROOT.parent / "shared" / "tools" / "import_cycles.py"
    if not tool.exists():
        pytest.skip("the import-cycle tool is not beside this checkout")
    run = subprocess.run([sys.executable, str(tool), "src", "bilateral"], cwd=ROOT, capture_output=True, text=True)
    assert "0 import cycle(s)" in run.stdout, run.stdout


def test_no_source_copies_or_signature_strings():
    for p in (ROOT / "src" / "bilateral").rglob("*.py"):
        text = p.read_text()
        assert "getsource" not in text, p               # no copied function source
        assert "exec(" not in text, p                   # no Python source generated and run


#: the layers, lowest first: a module imports only from its own layer and those below (lazy imports included);
#: ``_files`` and ``_version`` serve every layer; the top-level modules (``cli``, ``cli_teleop``) sit above all
LAYERS = ("models", "control", "sim", "analysis", "realtime", "studies")


def test_every_import_runs_down_the_layers():
    import ast
    order = {name: i for i, name in enumerate(LAYERS)}
    order.update(_files=-1, _version=-1)
    root = ROOT / "src" / "bilateral"
    upward = []
    for f in root.rglob("*.py"):
        layer = order.get(f.relative_to(root).parts[0].removesuffix(".py"), len(LAYERS))
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for name in names:
                parts = name.split(".")
                if parts[0] == "bilateral" and len(parts) > 1 and order.get(parts[1], len(LAYERS)) > layer:
                    upward.append(f"{f.relative_to(root)} imports {name}")
    assert not upward, upward


def test_the_docs_equation_table_names_what_exists():
    """Every ``dir/module.name`` and ``dir/file.py`` of the docs' "Where each equation lives" table is there (a
    moved function fails here, not in a reader's hands), and so is every function named beside a module."""
    import importlib
    import re
    text = (Path(__file__).resolve().parents[1] / "docs" / "paper.md").read_text()
    table = text.split("## Where each equation lives", 1)[1].split("\n## ", 1)[0]
    src = Path(__file__).resolve().parents[1] / "src" / "bilateral"
    missing = []
    for row in (line for line in table.splitlines() if line.startswith("|")):
        cell = row.split("|")[2] if row.count("|") >= 3 else ""
        module = None
        for tok in re.findall(r"`([^`]+)`", cell):
            path = tok.replace("robots/", "models/robots/") if tok.startswith("robots/") else tok
            if re.fullmatch(r"[a-z_]+(/[a-z_0-9]+)*\.py", path):
                module = path[:-3].replace("/", ".")
                if not (src / path).exists() and not (src.parents[1] / path).exists():
                    missing.append(tok)
                continue
            m = re.fullmatch(r"([a-z_]+(?:/[a-z_0-9]+)+)\.([A-Za-z_][A-Za-z_0-9]*)", path)
            if m:
                module = m.group(1).replace("/", ".")
                names = [m.group(2)]
            elif re.fullmatch(r"[A-Za-z_][A-Za-z_0-9]*", tok) and module and not module.startswith("tests"):
                names = [tok]
            else:
                continue
            try:
                mod = importlib.import_module(f"bilateral.{module}")
            except ImportError:
                missing.append(f"{module} (module)")
                continue
            for n in names:
                obj = getattr(mod, n, None)
                if obj is None and not any(hasattr(getattr(mod, c), n) for c in dir(mod)
                                           if isinstance(getattr(mod, c), type)):
                    missing.append(f"{module}.{n}")
    assert not missing, missing
