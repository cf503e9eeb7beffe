"""The code base's shape: one-way layers, ``__all__`` everywhere, documented public names, sizes.

These read the source (``ast``), never run it, so they are quick and name the file and line
of each violation. The layer order is the data flow of ``lavctl/__init__.py``'s docstring:
a module may import its own layer and the layers before it, never a later one (lazy imports
inside functions count too: an upward import is an upward dependency wherever it sits).
"""

from __future__ import annotations

import ast
import functools
import importlib
import inspect
import re
from pathlib import Path

import pytest

import lavctl

PACKAGE = Path(lavctl.__file__).resolve().parent
REPO = PACKAGE.parent

# The layers, first to last. A module belongs to the first entry that is its dotted name or
# a prefix of it (``dynamics`` holds ``dynamics.servo``).
LAYERS: tuple[tuple[str, ...], ...] = (
    ("conventions", "units", "errors", "strict_toml", "model_files", "bounds", "fileio", "plausibility", "codegen",
     "fields"),
    ("hardware_sections",),
    ("params",),
    ("dynamics",),
    ("controllers",),
    ("vehicle", "leg_response"),
    ("integrator",),
    ("flight", "metrics"),
    ("sensing",),
    ("closed_loop",),
    ("linear",),
    ("tuning",),
    ("identification",),
    ("exploration",),
    ("plotting",),
    ("report",),
    ("cli", "__main__"),
)
MAX_MODULE_LINES = 900
MAX_FUNCTION_LINES = 120


def _modules() -> list[tuple[str, Path]]:
    """Every module of the package as (dotted name without ``lavctl.``, path)."""
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        out.append((".".join(parts), path))
    return out


MODULES = _modules()


def _layer(name: str) -> int:
    for k, layer in enumerate(LAYERS):
        if any(name == m or name.startswith(m + ".") for m in layer):
            return k
    raise AssertionError(f"lavctl.{name} is in no layer of tests/test_layout.py's LAYERS: place it there")


@functools.lru_cache(maxsize=None)
def _tree(path: Path) -> ast.Module:
    """The module's syntax tree, parsed once for all the checks here."""
    return ast.parse(path.read_text(encoding="utf-8"), str(path))


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


def _imports(name: str, path: Path):
    """(line, imported lavctl module, imported names) for every import of a lavctl module in the file."""
    tree = _tree(path)
    base = name.split(".") if _is_package(path) else name.split(".")[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                stem = base[:len(base) - (node.level - 1)] if node.level > 1 else base
                target = ".".join([*stem, *(node.module.split(".") if node.module else [])])
            elif node.module and (node.module == "lavctl" or node.module.startswith("lavctl.")):
                target = node.module.removeprefix("lavctl").removeprefix(".")
            else:
                continue
            yield node.lineno, target, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("lavctl."):
                    yield node.lineno, a.name.removeprefix("lavctl."), []


def _resolve(target: str, names: list[str]) -> list[str]:
    """The modules an import reaches: ``from .pkg import mod`` reaches ``pkg.mod`` when that is a module."""
    known = {m for m, _ in MODULES}
    out = []
    for n in names or [None]:
        sub = f"{target}.{n}" if target and n else (n if n else target)
        out.append(sub if sub in known else target)
    return out


@pytest.mark.parametrize("name,path", MODULES, ids=[m or "lavctl" for m, _ in MODULES])
def test_no_module_imports_a_later_layer(name, path):
    if name == "":  # the package's lazy index may name every layer
        return
    mine = _layer(name)
    bad = []
    for line, target, names in _imports(name, path):
        for mod in _resolve(target, names):
            if mod == "":  # ``from lavctl import __version__`` and the like: the package root
                continue
            if _layer(mod) > mine:
                bad.append(f"{path.relative_to(REPO)}:{line}: lavctl.{name} (layer {mine}) imports "
                           f"lavctl.{mod} (layer {_layer(mod)})")
    assert not bad, "\n".join(bad)


PUBLIC = [(m, p) for m, p in MODULES if not any(part.startswith("_") for part in m.split(".")) and m]


def _static_all(path: Path):
    tree = _tree(path)
    for node in tree.body:
        targets = (node.targets if isinstance(node, ast.Assign)
                   else [node.target] if isinstance(node, ast.AnnAssign) else [])
        if any(isinstance(t, ast.Name) and t.id == "__all__" for t in targets):
            return ast.literal_eval(node.value)
    return None


@pytest.mark.parametrize("name,path", PUBLIC, ids=[m for m, _ in PUBLIC])
def test_every_public_module_declares_all(name, path):
    names = _static_all(path)
    assert names is not None, f"{path.relative_to(REPO)}: no __all__ (a list of string literals)"
    assert len(set(names)) == len(names), f"{path.relative_to(REPO)}: __all__ repeats a name"
    module = importlib.import_module(f"lavctl.{name}")
    missing = [n for n in names if not hasattr(module, n)]
    assert not missing, f"{path.relative_to(REPO)}: __all__ names what the module does not define: {missing}"


@pytest.mark.parametrize("name,path", MODULES, ids=[m or "lavctl" for m, _ in MODULES])
def test_no_private_name_is_imported_across_modules(name, path):
    bad = [f"{path.relative_to(REPO)}:{line}: imports {n} from lavctl.{target}"
           for line, target, names in _imports(name, path) for n in names
           if n.startswith("_") and not n.startswith("__")]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("name,path", MODULES, ids=[m or "lavctl" for m, _ in MODULES])
def test_modules_and_functions_stay_readable_in_size(name, path):
    text = path.read_text(encoding="utf-8")
    lines = text.count("\n") + 1
    assert lines <= MAX_MODULE_LINES, f"{path.relative_to(REPO)}: {lines} lines (at most {MAX_MODULE_LINES})"
    long = [f"{path.relative_to(REPO)}:{node.lineno}: {node.name} has {node.end_lineno - node.lineno + 1} lines"
            for node in ast.walk(_tree(path))
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
            and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES]
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines:\n" + "\n".join(long)


# --- the public API --------------------------------------------------------------------------


def test_the_public_api_is_large_enough_and_every_name_imports():
    assert len(lavctl.__all__) >= 30
    assert len(set(lavctl.__all__)) == len(lavctl.__all__)
    for n in lavctl.__all__:
        assert getattr(lavctl, n) is not None, n
    assert set(lavctl.__all__) <= set(dir(lavctl))  # dir() lists the lazy names before they are loaded


_SECTION = re.compile(r"^\s*(Parameters|Returns|Yields|Attributes|Raises|Notes|Examples|See Also)\n\s*-{3,}\s*$",
                      re.MULTILINE)


def _documented(obj) -> str | None:
    """Why ``obj``'s docstring is not a numpydoc one that names its parameters, or None if it is."""
    doc = inspect.getdoc(obj)
    if not doc or not doc.strip():
        return "no docstring"
    if inspect.isclass(obj):
        init = obj.__dict__.get("__init__")
        target = obj if init is None or getattr(obj, "__dataclass_fields__", None) else init
    elif callable(obj):
        target = obj
    else:
        return None
    try:
        params = [p for p in inspect.signature(target).parameters.values()
                  if p.name not in ("self", "cls") and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
    except (TypeError, ValueError):
        return None
    if not params:
        return None
    if not _SECTION.search(doc):
        return "no numpydoc section (Parameters or Attributes) for its " + ", ".join(p.name for p in params)
    missing = [p.name for p in params if not re.search(rf"^\s*{re.escape(p.name)}\b.*(:|$)", doc, re.MULTILINE)
               and not re.search(rf"\b{re.escape(p.name)}\b", doc)]
    return f"parameters not described: {', '.join(missing)}" if missing else None


# Constants (AXES, TABLE4, ...) are documented in their module's docstring and a ``#:`` comment.
CALLABLE_API = sorted(n for n in lavctl.__all__
                      if inspect.isclass(getattr(lavctl, n)) or inspect.isfunction(getattr(lavctl, n)))


@pytest.mark.parametrize("name", CALLABLE_API)
def test_every_public_name_has_a_numpydoc_docstring(name):
    obj = getattr(lavctl, name)
    problem = _documented(obj)
    assert problem is None, f"lavctl.{name}: {problem}"


def test_the_lazy_index_and_all_name_the_same_names():
    assert sorted(lavctl.__all__) == sorted(lavctl._EXPORTS)


def test_the_quick_tiers_lists_name_tests_and_fixtures_that_exist():
    """tests/quick_tier.py's names stay true: a renamed test or fixture would silently join the tier."""
    import sys

    sys.path.insert(0, str(REPO))
    from tests.quick_tier import HEAVY_FIXTURES, HEAVY_TESTS, MODULE_SECONDS

    functions: dict[str, list[ast.FunctionDef]] = {}  # each test file parsed once

    def defined(path):
        if path not in functions:
            tree = ast.parse((REPO / path).read_text(encoding="utf-8"))
            functions[path] = [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)]
        return functions[path]

    for entry in sorted(HEAVY_TESTS):
        path, name = entry.split("::")
        assert name in {n.name for n in defined(path)}, f"tests/quick_tier.py: {entry} names no test"
    for entry in sorted(HEAVY_FIXTURES):
        path, name = entry.split("::")
        fixtures = {n.name for n in defined(path) if any("fixture" in ast.unparse(d) for d in n.decorator_list)}
        assert name in fixtures, f"tests/quick_tier.py: {entry} names no fixture"
    for path in MODULE_SECONDS:  # the workers' order (conftest.py) names modules that exist
        assert (REPO / path).is_file(), f"tests/quick_tier.py: MODULE_SECONDS names {path}, which does not exist"


def test_the_code_passes_ruff():
    """The house style (pyproject.toml's [tool.ruff]) holds over the whole repository."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "--quiet", str(REPO)],
                          capture_output=True, text=True, cwd=REPO)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-1000:]


def test_every_subpackage_is_installed():
    # pyproject.toml lists the packages by name: a new subpackage left out installs without it (lavctl.report
    # was, and `pip install . && lavctl report` failed with "No module named 'lavctl.report'").
    import tomllib

    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]["packages"])
    found = {".".join(("lavctl",) + p.parent.relative_to(PACKAGE).parts) for p in PACKAGE.rglob("__init__.py")}
    assert found <= listed, f"not in pyproject.toml's packages: {sorted(found - listed)}"
