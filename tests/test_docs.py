"""The README and docs/ as a user reads them: every Python block runs as written, every link resolves.

A page's blocks run in order in one fresh folder, in one subprocess: its ```python blocks
share one namespace (a page may build on an earlier block), and its ```bash / ```console
blocks run where they stand, so a Python block that needs a file a command writes finds
it. A block preceded by ``<!-- no-run: reason -->`` is skipped; pages without Python
blocks are not run (their commands are covered by the CLI tests).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest

from .conftest import REPO
from .figures import decimals, rounds_to

PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
#: Pages whose blocks fly, fit or compile for more than a few seconds.
SLOW_PAGES = {"python.md", "identification.md", "sweeps.md"}
FENCE = re.compile(r"^```(\w*)\n(.*?)^```\s*$", re.S | re.M)
NO_RUN = re.compile(r"<!--\s*no-run:(.*?)-->\s*$", re.S)
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


@dataclass
class Block:
    language: str
    code: str
    line: int
    no_run: str | None  # the reason, when the page marks the block not to run


def blocks(page: Path) -> list[Block]:
    text = page.read_text(encoding="utf-8")
    found = []
    for m in FENCE.finditer(text):
        before = text[:m.start()].rstrip("\n")
        marker = NO_RUN.search(before.rsplit("\n", 1)[-1])
        found.append(Block(m.group(1), m.group(2), text.count("\n", 0, m.start()) + 1,
                           marker.group(1).strip() if marker else None))
    return found


def _commands(block: Block) -> str:
    """Shell text of a bash block, or of a console block's ``$ `` lines."""
    if block.language == "bash":
        return block.code
    return "\n".join(line[2:] for line in block.code.splitlines() if line.startswith("$ "))


#: A ``print(...)`` line whose comment ends in a bracketed list of numbers states what it prints: the docs
#: test checks each printed number against the list's, to half a unit in the last digit shown (an integer 0:
#: exactly 0, to 1e-12).
STATED_PRINT = re.compile(r"^(\s*)print\((.*)\)(\s*#.*?(\[[-+\d.,e ]+\]))\s*$")
NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?")

#: The page script's checker of stated prints (prints as ``print`` would, then compares).
CHECK_PRINT = '''
def _stated_print(stated, where, *args):
    import io, re
    buf = io.StringIO()
    print(*args, file=buf)
    text = buf.getvalue()
    sys.stdout.write(text)
    from tests.figures import rounds_to  # the page runs with the checkout on its path

    number = re.compile(NUMBER)
    shown, got = number.findall(stated), number.findall(text)
    if len(shown) != len(got) or not all(rounds_to(s, float(g), exact_zero=True) for s, g in zip(shown, got)):
        raise AssertionError(f"{where}: the page says it prints {stated}, it printed {text.strip()}")
'''


def stated_prints(code: str, where: str) -> str:
    """``code`` with each stated print (:data:`STATED_PRINT`) turned into a call of the checker."""
    out = []
    for i, line in enumerate(code.splitlines(), 1):
        m = STATED_PRINT.match(line)
        out.append(f"{m.group(1)}_stated_print({m.group(4)!r}, {where + f', line {i}'!r}, {m.group(2)}){m.group(3)}"
                   if m else line)
    return "\n".join(out) + "\n"


def page_script(page: Path) -> str:
    """One Python script that runs the page's blocks in order, naming each block as it starts."""
    parts = ["import subprocess, sys", f"NUMBER = {NUMBER.pattern!r}", CHECK_PRINT,
             "namespace = {'__name__': '__main__', '_stated_print': _stated_print}"]
    for b in blocks(page):
        if b.no_run is not None:
            continue
        where = f"{page.name}, block at line {b.line}"
        if b.language == "python":
            parts.append(f"print({where!r}, file=sys.stderr, flush=True)")
            parts.append(f"exec(compile({stated_prints(b.code, where)!r}, {where!r}, 'exec'), namespace)")
        elif b.language in ("bash", "console"):
            # The commands' own output goes to stderr: stdout is the Python blocks' prints.
            parts.append(f"print({where!r}, file=sys.stderr, flush=True)")
            parts.append(f"subprocess.run(['bash', '-euo', 'pipefail', '-c', {_commands(b)!r}], check=True, "
                         "stdout=sys.stderr)")
    return "\n".join(parts) + "\n"


def runnable(page: Path) -> bool:
    return any(b.language == "python" and b.no_run is None for b in blocks(page))


def run_page(page: Path, folder: Path) -> subprocess.CompletedProcess:
    # `lavctl` in a page's commands is this checkout's, whatever is installed.
    bin_dir = folder / ".bin"
    bin_dir.mkdir()
    shim = bin_dir / "lavctl"
    shim.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m lavctl "$@"\n', encoding="utf-8")
    shim.chmod(0o755)
    env = {**os.environ, "MPLBACKEND": "Agg", "PYTHONPATH": str(REPO),
           "PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}"}
    script = folder / ".page.py"
    script.write_text(page_script(page), encoding="utf-8")
    return subprocess.run([sys.executable, str(script)], cwd=folder, env=env, capture_output=True, text=True,
                          timeout=900)


def _page_params():
    for page in PAGES:
        if runnable(page):
            marks = [pytest.mark.slow] if page.name in SLOW_PAGES else []
            yield pytest.param(page, marks=marks, id=str(page.relative_to(REPO)))


@pytest.mark.parametrize("page", list(_page_params()))
def test_python_blocks_run_as_written(page, tmp_path):
    proc = run_page(page, tmp_path)
    assert proc.returncode == 0, proc.stderr[-4000:]
    if page.name == "identification.md":
        # The fit from Python prints Ksd first: Table 2's 0.005 V*s/deg, per degree as the
        # model file has it (a per-rad value would be 57 times larger). 5 %: the fit's
        # relative SE on these 2 x 20 s of noisy synthetic data is about 1 %.
        first = proc.stdout.splitlines()[0].split()
        assert first[1] == "V*s/deg" and float(first[0]) == pytest.approx(0.005, rel=0.05)
        assert (tmp_path / "fitted_py.toml").exists() and (tmp_path / "fit_py.png").exists()
        assert (tmp_path / "fitted.toml").exists() and (tmp_path / "fit.png").exists()  # the CLI's


def test_the_pages_with_code_are_run():
    # Guards the runner itself: a page regex that found no block would pass every page.
    names = {p.name for p in PAGES if runnable(p)}
    assert {"README.md", "python.md", "identification.md"} <= names


def test_no_run_markers_give_a_reason():
    marked = [(p.name, b.line, b.no_run) for p in PAGES for b in blocks(p) if b.no_run is not None]
    assert all(reason for _, _, reason in marked), marked
    assert len(marked) <= 3, marked  # sparingly: each one is a block nobody checks


def test_page_script_keeps_order_and_honours_no_run(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(textwrap.dedent("""\
        ```python
        x = 1
        ```
        <!-- no-run: would fail -->
        ```python
        raise SystemExit(3)
        ```
        ```bash
        echo hello > made.txt
        ```
        ```python
        print(x, open("made.txt").read().strip())
        ```
        """), encoding="utf-8")
    assert [b.no_run for b in blocks(page)] == [None, "would fail", None, None]
    proc = run_page(page, tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "1 hello"


@pytest.mark.parametrize("stated, passes", [("[0.333, 0, 2.0e+01]", True), ("[0.334, 0, 20]", False),
                                            ("[0.333, 0]", False), ("[0.333, 1e-3, 20]", False)])
def test_a_stated_print_is_checked_to_the_digits_it_shows(tmp_path, stated, passes):
    # 1/3 shown as 0.333 passes and as 0.334 fails; 0 means 0 (not 0 +- 0.5); a missing number fails.
    page = tmp_path / "page.md"
    page.write_text(f"```python\nprint([1 / 3, 0, 20.0])  # the values: {stated}\n```\n", encoding="utf-8")
    proc = run_page(page, tmp_path)
    assert (proc.returncode == 0) == passes, proc.stderr
    assert proc.stdout.strip().endswith("[0.3333333333333333, 0, 20.0]")
    if not passes:
        assert f"page.md, block at line 1, line 1: the page says it prints {stated}" in proc.stderr


def test_the_readmes_stated_prints_are_checked():
    stated = [line for b in blocks(REPO / "README.md") if b.language == "python"
              for line in b.code.splitlines() if STATED_PRINT.match(line)]
    assert len(stated) >= 2, stated  # the CoG and the hover speeds


def _slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    text = FENCE.sub("", page.read_text(encoding="utf-8"))
    return {_slug(m.group(1)) for m in re.finditer(r"^#+ (.*)$", text, re.M)}


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_relative_links_point_to_existing_files_and_headings(page):
    text = FENCE.sub("", page.read_text(encoding="utf-8"))
    links = [m.group(1) for m in LINK.finditer(text)]
    for link in links:
        if re.match(r"^[a-z]+:", link):  # http:, https:, mailto:
            continue
        path, _, anchor = link.partition("#")
        target = (page.parent / path).resolve() if path else page
        assert target.exists(), f"{page.name}: link {link!r}: no such file"
        if anchor and target.suffix == ".md":
            assert anchor in _anchors(target), f"{page.name}: link {link!r}: no such heading in {target.name}"


def test_readme_figure_is_small_and_exists():
    image = REPO / "docs" / "images" / "table4_flights.png"
    assert "docs/images/table4_flights.png" in (REPO / "README.md").read_text(encoding="utf-8")
    assert 0 < image.stat().st_size < 100_000


def test_readme_keeps_the_two_setup_commands():
    # .ci/run runs the second one; the first is the main job.
    text = (REPO / "README.md").read_text(encoding="utf-8")
    assert "python3 -m venv .venv && . .venv/bin/activate && pip install . && lavctl report" in text
    assert 'python3 -m venv .venv && . .venv/bin/activate && pip install ".[test]" && python -m pytest' in text
    ci = (REPO / ".ci" / "run").read_text(encoding="utf-8")
    assert re.search(r'^pip install (--quiet )?"\.\[test\]" && python -m pytest$', ci, re.M)


def _cli_sections() -> dict[str, str]:
    text = (REPO / "docs" / "cli.md").read_text(encoding="utf-8")
    return {m.group(1): m.group(2) for m in re.finditer(r"^## ([^\n]+)\n(.*?)(?=^## |\Z)", text, re.S | re.M)}


def test_cli_reference_covers_every_command_and_option():
    from lavctl.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    sections = _cli_sections()
    for name, sp in sub.items():
        assert name in sections, f"docs/cli.md has no section '## {name}'"
        section = sections[name]
        for action in sp._actions:
            for option in action.option_strings:
                if option not in ("-h", "--help"):
                    assert f"`{option}" in section, f"docs/cli.md, {name}: {option} not documented"
        assert re.search(rf"^(\$ )?lavctl {re.escape(name)}\b", section, re.M), f"docs/cli.md, {name}: no example"


def test_cli_reference_gains_example_loads(tmp_path):
    from lavctl import load_gains

    section = _cli_sections()["Gains files"]
    toml = FENCE.search(section)
    assert toml and toml.group(1) == "toml"
    path = tmp_path / "gains.toml"
    path.write_text(toml.group(2), encoding="utf-8")
    gains = load_gains(path)
    assert gains.roll.tf == pytest.approx(0.167, abs=1e-12)  # read back exactly as written


# ------------------------------------------------------------------ the CLI examples' output

#: A ``$ lavctl ...`` example: a bare fenced block whose first line is the command, the rest its output.
CLI_EXAMPLE = re.compile(r"^```\n\$ (lavctl [^\n]*)\n(.*?)^```\s*$", re.S | re.M)
#: Where the page abridges a line: the rest of it, or a part of it, left out.
ELISION = re.compile(r"\s*\(\.\.\.\)|\s*\.\.\.")


def cli_examples(page: Path) -> list[tuple[str, list[str]]]:
    text = page.read_text(encoding="utf-8")
    return [(m.group(1), [line for line in m.group(2).splitlines() if line.strip()])
            for m in CLI_EXAMPLE.finditer(text)]


def shown_line_fits(shown: str, line: str) -> bool:
    """Whether an output ``line`` is what the page ``shows`` of it: the same text, where the page's ``...`` and
    ``(...)`` stand for any text (the line's end, or a part between two shown parts)."""
    parts = [p for p in ELISION.split(shown) if p]
    if not parts or not line.startswith(parts[0]):
        return False
    at = len(parts[0])
    for p in parts[1:]:
        k = line.find(p.strip(), at)
        if k < 0:
            return False
        at = k + len(p.strip())
    return at == len(line) or bool(re.search(r"(\(\.\.\.\)|\.\.\.)$", shown.rstrip()))


def output_problems(shown: list[str], output: str) -> list[str]:
    """The shown lines the output does not have, in order (each shown line fits a later output line)."""
    lines, at, missing = output.splitlines(), 0, []
    for s in shown:
        hit = next((k for k in range(at, len(lines)) if shown_line_fits(s, lines[k])), None)
        if hit is None:
            missing.append(s)
        else:
            at = hit + 1
    return missing


def _broken_model(folder: Path) -> None:
    from .conftest import PROTOTYPE

    text = PROTOTYPE.read_text(encoding="utf-8")
    at = text.index("mass = { value = 45,", text.index("[leg.link_b]"))
    (folder / "broken.toml").write_text(text[:at] + "mass = { value = -45," + text[at + len("mass = { value = 45,"):],
                                        encoding="utf-8")


#: Files an example needs, made in its folder first.
CLI_EXAMPLE_SETUP = {"lavctl params --model broken.toml": _broken_model}


@pytest.mark.parametrize("command, shown", cli_examples(REPO / "docs" / "cli.md"), ids=lambda v: v
                         if isinstance(v, str) else "")
def test_the_cli_examples_print_what_the_page_shows(command, shown, tmp_path):
    # Each figure of an example's output is the command's, as printed (its rounding); an abridged line
    # matches on the parts it shows. Timings are elided in the page ("(... 0 not converged)").
    if command in CLI_EXAMPLE_SETUP:
        CLI_EXAMPLE_SETUP[command](tmp_path)
    env = {**os.environ, "PYTHONPATH": str(REPO), "COLUMNS": "200"}
    proc = subprocess.run([sys.executable, "-m", *command.split()], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=600)
    missing = output_problems(shown, proc.stdout + proc.stderr)
    assert not missing, f"docs/cli.md, `{command}`: not in its output:\n" + "\n".join(missing) + \
        f"\n--- the output:\n{proc.stdout}{proc.stderr}"


def test_an_abridged_line_fits_only_the_text_it_shows():
    assert shown_line_fits("IPOPT check (... 0 not converged): largest ...", "IPOPT check (2.3 s, 0 not converged): "
                           "largest CoG difference 7.9e-09 um")
    assert not shown_line_fits("IPOPT check (... 1 not converged): largest ...", "IPOPT check (2.3 s, 0 not "
                               "converged): largest")
    assert shown_line_fits("stable below 0.178 (...)", "stable below 0.178 (down to 0.0001)")
    assert not shown_line_fits("stable below 0.178", "stable below 0.178 (down to 0.0001)")  # not abridged: whole
    assert not shown_line_fits("outside: 30.8 % of samples", "outside: 26.5 % of samples")
    assert output_problems(["b", "a"], "a\nb\n") == ["a"]  # in order


def test_the_readmes_counts_are_the_codes(request):
    import lavctl

    text = (REPO / "README.md").read_text(encoding="utf-8")
    assert int(re.search(r"`lavctl\.__all__` lists (\d+)", text).group(1)) == len(lavctl.__all__)
    stated = int(re.search(r"about ([\d,]+) tests in", text).group(1).replace(",", ""))
    items = request.session.items
    if len(items) < 1500:
        pytest.skip(f"{len(items)} tests collected: the quick tier's count needs the whole suite")
    quick = sum(1 for item in items if item.get_closest_marker("quick") is not None)
    # "about": within 5 %, so that a handful of new tests does not need the README edited.
    assert abs(quick / stated - 1) < 0.05, f"the quick tier has {quick} tests, the README says about {stated}"


# ------------------------------------------------------------------ figures computed from the model

#: A figure the built-in vehicle gives: ``NUMBER<!--py EXPRESSION-->``, the expression evaluated with
#: ``vehicle`` (lavctl.load_vehicle()), ``params``, ``hover`` (its hover trim), ``np`` and ``math``. The figure
#: must equal it to half a unit in its last digit (so a model file edited without the page fails).
PY_FIGURE = re.compile(r"([-+]?\d[\d,]*(?:\.\d+)?)<!--py (.+?)-->")


def py_figure_problems(text: str, where: str, namespace: dict) -> list[str]:
    problems = []
    for m in PY_FIGURE.finditer(text):
        shown = m.group(1).replace(",", "")
        try:
            value = float(eval(m.group(2), dict(namespace)))  # noqa: S307 - the page's own expression
        except Exception as exc:  # noqa: BLE001 - a broken expression is a finding, named
            problems.append(f"{where}: {m.group(2)}: {type(exc).__name__}: {exc}")
            continue
        if not rounds_to(shown, value):
            problems.append(f"{where}: {m.group(2)}: the page says {m.group(1)}, the model "
                            f"{value:.{decimals(shown) + 2}f}")
    return problems


@pytest.fixture(scope="module")
def model_namespace():
    import math

    import numpy as np

    import lavctl

    vehicle = lavctl.load_vehicle()
    return {"vehicle": vehicle, "params": vehicle.params, "hover": vehicle.hover_trim(), "np": np, "math": math,
            "lavctl": lavctl}


def test_the_pages_model_figures_are_the_models(model_namespace):
    found = {p.name: len(PY_FIGURE.findall(p.read_text(encoding="utf-8"))) for p in PAGES}
    assert found["readings.md"] >= 10 and found["model-file.md"] >= 5, found
    problems = [q for p in PAGES for q in py_figure_problems(p.read_text(encoding="utf-8"), p.name, model_namespace)]
    assert not problems, "\n".join(problems)


def test_a_model_figure_edited_by_hand_or_misspelt_fails(model_namespace):
    assert py_figure_problems("3,667<!--py hover.speed_rpm[0]-->", "p", model_namespace) == []
    assert py_figure_problems("3,668<!--py hover.speed_rpm[0]-->", "p", model_namespace) == [
        "p: hover.speed_rpm[0]: the page says 3,668, the model 3667.33"]
    assert py_figure_problems("1<!--py hover.sped_rpm[0]-->", "p", model_namespace)[0].startswith(
        "p: hover.sped_rpm[0]: AttributeError")
