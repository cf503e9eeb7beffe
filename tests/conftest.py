"""Shared fixtures (the prototype vehicle, its analysis point and tuner, model-file copies, a
finite-difference Jacobian) and the ``quick`` tier: every test not marked ``slow`` and not
heavy (:mod:`tests.quick_tier`). Under pytest-xdist (``-n auto --dist loadscope``, the default
``addopts``) each module runs on one worker, so its module-scoped fixtures are built once; the
session-scoped ones here are built once per worker.
"""

from __future__ import annotations

import os

# One BLAS thread per process, set before numpy loads OpenBLAS (the workers inherit it, and so do the
# CLI subprocesses the tests start): two workers fill the two cores, and OpenBLAS's own threads then
# only wait on each other (measured: the yaw tuning under a two-core load takes 13.6 s with the
# default threads, 9.6 s with one; the results are the same to rounding).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import lavctl  # noqa: E402

from .quick_tier import HEAVY_FIXTURES, HEAVY_TESTS, MODULE_SECONDS  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
MODELS = REPO / "models"
PROTOTYPE = MODELS / "prototype.toml"


@pytest.fixture(scope="session")
def vehicle() -> lavctl.Vehicle:
    """The paper's prototype, loaded once for the whole session (its Functions are cached)."""
    return lavctl.load_vehicle(PROTOTYPE)


@pytest.fixture(scope="session")
def params(vehicle):
    return vehicle.params


@pytest.fixture(scope="session")
def point(vehicle):
    """The analysis's operating point (pose, NLP allocation, linear model), built once per worker."""
    return lavctl.analysis_point(vehicle)


@pytest.fixture(scope="session")
def designer(vehicle, point):
    """The tuner at that point; its caches (limits, reachable set) are deterministic, so sharing it is safe."""
    return lavctl.Designer(vehicle, point)


@pytest.fixture
def model_copy(tmp_path):
    """Write a copy of the prototype file with text replacements; returns its path.

    Each ``(old, new)`` pair must occur exactly once in the file, so a test
    cannot silently edit nothing.
    """

    def make(*replacements, name="edited.toml"):
        text = PROTOTYPE.read_text(encoding="utf-8")
        for old, new in replacements:
            count = text.count(old)
            assert count == 1, f"{old!r} occurs {count} times in the prototype file"
            text = text.replace(old, new)
        path = tmp_path / name
        path.write_text(text, encoding="utf-8")
        return path

    return make


#: The tuned roll gains the issue-27 tables use (kp, kd, tf), the report's in-flight refinement of Table 3.
TUNED_ROLL = (0.1094065862800657, 0.17555828911393925, 0.16735926842463228)


def on_prototype(path: Path, section: str, key: str, value, unit: str) -> lavctl.Vehicle:
    """The prototype with one optional section of one entry (``vehicle.base``), written to ``path`` and loaded."""
    return write_on_prototype(path, {section: {key: (value, unit)}})


def write_on_prototype(path: Path, sections: dict) -> lavctl.Vehicle:
    """The prototype with optional ``sections`` ({section: {key: (value, unit)}}), written to ``path`` and loaded."""
    text = f'[vehicle]\nname = "{path.stem}"\ndescription = "test"\nbase = "prototype"\n'
    for section, entries in sections.items():
        text += f"\n[{section}]\n" + "".join(f'{key} = {{ value = {value!r}, unit = "{unit}", source = "test" }}\n'
                                              for key, (value, unit) in entries.items())
    path.write_text(text, encoding="utf-8")
    return lavctl.load_vehicle(path)


def central_jacobian(fun, x0, steps) -> np.ndarray:
    """Central finite-difference Jacobian of ``fun`` (array -> array) at ``x0``.

    ``steps`` gives the step per input; the truncation error is O(step^2).
    """
    x0 = np.asarray(x0, dtype=float)
    f0 = np.asarray(fun(x0), dtype=float).ravel()
    jac = np.empty((f0.size, x0.size))
    for k in range(x0.size):
        dx = np.zeros_like(x0)
        dx[k] = steps[k]
        jac[:, k] = (np.asarray(fun(x0 + dx)).ravel() - np.asarray(fun(x0 - dx)).ravel()) / (2 * steps[k])
    return jac


@pytest.fixture
def rng():
    """Seeded generator, fresh per test: every random case is reproducible on its own."""
    return np.random.default_rng(20261213)


def _fixture_keys(item) -> set[str]:
    """``file::name`` of the fixtures a test uses, each where it is defined."""
    keys = set()
    for name, defs in item._fixtureinfo.name2fixturedefs.items():
        base = defs[-1].baseid or ""
        where = base.split("::")[0] if base.endswith(".py") or "::" in base else f"{base}/conftest.py"
        keys.add(f"{where}::{name}")
    return keys


def pytest_collection_modifyitems(config, items):
    # Longest modules first (``--no-loadscope-reorder`` in addopts: xdist keeps this order). Both
    # workers collect alike, so the order is the same on each, as xdist requires.
    counts: dict[str, int] = {}
    for item in items:
        counts[item.nodeid.split("::")[0]] = counts.get(item.nodeid.split("::")[0], 0) + 1

    def cost(item):
        module = item.nodeid.split("::")[0]
        return -MODULE_SECONDS.get(module, 0.1 * counts[module])

    items.sort(key=cost)  # stable: a module's tests keep their order
    for item in items:
        name = item.nodeid.split("[")[0]
        if item.get_closest_marker("slow") is None and name not in HEAVY_TESTS \
                and not (_fixture_keys(item) & HEAVY_FIXTURES):
            item.add_marker(pytest.mark.quick)
