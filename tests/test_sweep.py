"""``lavctl sweep`` end to end on the real evaluator: the table, the page, resume, workers, Dask, bad input.

Every flight here is the built-in prototype with rule allocation, 0.3-0.5 s long, so a case costs a few
hundredths of a second and the compiled loop comes from the cache after the first test. One uninterrupted
run on two local workers (the module's ``reference`` fixture) is what every other way of running the same
spec must reproduce: the consolidated ``results.parquet`` is compared byte for byte, which covers the rows,
their order, the column types and the table's metadata at once. Byte equality is the right tolerance: a row
depends only on its case and the compiled loop (``lavctl.exploration.batch.evaluate_cases``), so any split
of the cases over processes, groups or a cluster must give the same floats, not merely close ones.
"""

from __future__ import annotations

import contextlib
import io
import math
import re
import shutil
import socket
from pathlib import Path

import pytest
import scipy.stats

from lavctl import load_params
from lavctl.cli import main
from lavctl.dynamics.tunable import nominal_value
from lavctl.exploration import read_table
from lavctl.exploration.cases import METRICS
from lavctl.exploration.sweep import run_sweep
from lavctl.exploration.table import numpy_columns
from lavctl.vehicle import resolve_model_path

from .refusal import Refusal, assert_refused, snapshot

SPEC = """\
[sweep]
sampler = "sobol"
samples = 8
seed = 3
allocation = "rule"

[[flight]]
pattern = 1
duration = 0.5

[[flight]]
reference_deg = [0, 2, 0]
name = "roll 2"
duration = 0.3

[parameters."body.mass"]
relative = 0.1

[parameters."gains.pitch.kp"]
relative = 0.3

[[requirement]]
metric = "tracking.iae_deg_s"
max = 1.95
"""
SAMPLES, FLIGHTS = 8, ("pattern 1", "roll 2")
CASES = SAMPLES * len(FLIGHTS)
VARIED = ("body.mass", "gains.pitch.kp")


def _cli(argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in argv])
        except SystemExit as exc:
            code = exc.code
    return code, out.getvalue(), err.getvalue()


def _counts(stdout: str) -> tuple[int, int, int]:
    """(total, flown, already in the table) from the command's first line."""
    m = re.match(r"(\d+) cases: (\d+) flown in [\d.]+ s, (\d+) already in the table; not finished: none$",
                 stdout.splitlines()[0])
    assert m, stdout
    return int(m[1]), int(m[2]), int(m[3])


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The spec, flown once uninterrupted on two workers through the CLI: (spec path, out folder, stdout)."""
    folder = tmp_path_factory.mktemp("sweep")
    spec = folder / "sweep.toml"
    spec.write_text(SPEC, encoding="utf-8")
    code, out, err = _cli(["sweep", spec, "--out", folder / "ref", "--workers", "2"])
    assert code == 0, err
    return spec, folder / "ref", out


def test_sweep_writes_one_ok_row_per_case_the_page_and_the_probability(reference):
    spec, out, stdout = reference
    assert (out / "index.html").is_file()
    table = read_table(out / "results.parquet")
    assert set(METRICS) | set(VARIED) <= set(table.column_names)
    rows = numpy_columns(table)
    assert len(rows["key"]) == len(set(rows["key"])) == CASES
    assert set(rows["status"]) == {"ok"}
    assert sorted(zip(rows["sample"].tolist(), rows["flight"].tolist())) == sorted(
        (s, f) for s in range(SAMPLES) for f in FLIGHTS)
    # A sample's values are shared by its flights and lie in nominal * (1 -+ r), SI (the spec's relative).
    params = load_params(resolve_model_path())
    nominal = {"body.mass": nominal_value(params, "body.mass"), "gains.pitch.kp": params.gains.pitch.kp}
    for name, spread in (("body.mass", 0.1), ("gains.pitch.kp", 0.3)):
        per_sample = {}
        for s, v in zip(rows["sample"], rows[name]):
            per_sample.setdefault(int(s), set()).add(float(v))
        assert all(len(v) == 1 for v in per_sample.values())
        values = [v.pop() for v in per_sample.values()]
        assert all(abs(v / nominal[name] - 1) < spread for v in values), (name, values)
        assert len(set(values)) == SAMPLES  # Sobol points are distinct
    assert all(math.isfinite(v) for v in rows["tracking.iae_deg_s"])

    assert _counts(stdout) == (CASES, CASES, 0)
    # The probability, recomputed from the table: a sample succeeds when every flight meets the requirement.
    met = {}
    for s, v in zip(rows["sample"], rows["tracking.iae_deg_s"]):
        met[int(s)] = met.get(int(s), True) and v <= 1.95
    k, n = sum(met.values()), len(met)
    # 1.95 deg*s lies inside the spread the pitch gain's +-30 % gives pattern 1 (about 1.87-2.06 on the
    # prototype), so both outcomes occur and a wrong count of either shows.
    assert 0 < k < n
    line = next(ln for ln in stdout.splitlines() if ln.startswith("gain set model: P("))
    m = re.search(r"= ([\d.]+) \[([\d.]+), ([\d.]+)\] \(95 % interval; (\d+) of (\d+) samples\)", line)
    assert m, line
    # Clopper-Pearson from its definition (beta quantiles); 5e-4 is the printed three decimals' rounding.
    low, high = scipy.stats.beta.ppf(0.025, k, n - k + 1), scipy.stats.beta.ppf(0.975, k + 1, n - k)
    assert (int(m[4]), int(m[5])) == (k, n)
    assert [float(m[i]) for i in (1, 2, 3)] == pytest.approx([k / n, low, high], abs=5e-4)
    assert stdout.splitlines()[-1] == f"wrote {out / 'results.parquet'} and {out / 'index.html'}"


def test_a_case_flown_again_from_its_key_gives_its_row(reference, tmp_path):
    import json

    spec, out, _ = reference
    rows = read_table(out / "results.parquet").to_pydict()
    i = 3
    key = rows["key"][i]
    code, stdout, err = _cli(["simulate", "--case", key, "--spec", spec, "--json", "--out", tmp_path / "c.csv"])
    assert code == 0, err
    data = json.loads(stdout)
    assert (data["key"], data["flight"], data["sample"]) == (key, rows["flight"][i], rows["sample"][i])
    # The same loop, values and gains: the sweep's row to the last bit.
    for m in METRICS:
        a, b = data["metrics"][m], rows[m][i]
        assert (a is None and math.isnan(b)) or a == b or (math.isnan(a) and math.isnan(b)), m
    assert (tmp_path / "c.csv").stat().st_size > 0
    code, _, err = _cli(["simulate", "--case", "0" * 16, "--spec", spec])
    assert code == 1 and err.startswith("lavctl: error: ") and "no case has the key '0000000000000000'" in err
    code, _, err = _cli(["simulate", "--case", key])
    assert code == 1 and "name its sweep spec with --spec" in err
    code, _, err = _cli(["simulate", "--case", key, "--spec", spec, "--dt", "0.002"])
    assert code == 1 and "--dt cannot change them" in err


def test_resume_after_an_interruption_flies_only_the_missing_cases(reference, tmp_path):
    spec, ref, _ = reference
    out = tmp_path / "out"

    def interrupt(done, total):
        if done > 0:  # the first group is in the table: stop as Ctrl-C would
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, out, workers=1, progress=interrupt, page=False)
    kept = read_table(out / "results.parquet")
    # One worker, 16 cases: groups of ceil(16 / (4 groups per worker)) = 4 (runner.default_group_size).
    assert kept.num_rows == 4
    # The table is what a resume must get right; the page it then writes is the one a fresh run writes
    # (checked above), and docs/sweeps.md resumes with it.
    code, stdout, err = _cli(["sweep", spec, "--out", out, "--workers", "2", "--resume", "--no-page"])
    assert code == 0, err
    assert _counts(stdout) == (CASES, CASES - 4, 4)
    assert (out / "results.parquet").read_bytes() == (ref / "results.parquet").read_bytes()
    final = numpy_columns(read_table(out / "results.parquet"))
    # The kept rows are in the final table unchanged (the resumed run did not fly them again).
    before = numpy_columns(kept)
    index = {k: i for i, k in enumerate(final["key"])}
    for i, key in enumerate(before["key"]):
        assert before["tracking.iae_deg_s"][i] == final["tracking.iae_deg_s"][index[key]]


def test_one_and_two_workers_give_the_same_table(reference, tmp_path):
    spec, ref, _ = reference
    code, stdout, err = _cli(["sweep", spec, "--out", tmp_path / "one", "--workers", "1", "--no-page"])
    assert code == 0, err
    assert not (tmp_path / "one" / "index.html").exists()
    assert (tmp_path / "one" / "results.parquet").read_bytes() == (ref / "results.parquet").read_bytes()


def test_dask_cluster_gives_the_local_table(reference, tmp_path):
    distributed = pytest.importorskip("distributed")
    spec, ref, _ = reference
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                  dashboard_address=None) as cluster:
        result = run_sweep(spec, tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False,
                           page=False)
    assert (result.run.total, result.run.done, result.run.skipped) == (CASES, CASES, 0)
    assert result.table_path.read_bytes() == (ref / "results.parquet").read_bytes()


# --- bad input ----------------------------------------------------------------------------------------

def _edit(old, new, name="s.toml"):
    """A setup writing the reference spec with one edit (which must occur exactly once) as ``name``."""
    assert SPEC.count(old) == 1, old

    def setup(folder: Path) -> None:
        (folder / name).write_text(SPEC.replace(old, new), encoding="utf-8")

    return setup


def _with_previous(spec_setup):
    """A setup that also copies the reference sweep's folder into the case's as ``prev``."""

    def setup(folder: Path) -> None:
        spec_setup(folder)
        shutil.copytree(_REFERENCE_OUT[0], folder / "prev")

    return setup


def _spec_folder(folder: Path) -> None:
    (folder / "s.toml").mkdir()


def _closed_port() -> int:
    with socket.socket() as s:  # nobody listens on it once this socket is closed
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# The reference sweep's folder, for the setups that copy it: the cases are built at import, before the module
# fixture has flown it, so the ``previous`` fixture fills this in.
_REFERENCE_OUT: list[Path] = []
_SAME = _edit("seed = 3", "seed = 3")
_OTHER = _edit("seed = 3", "seed = 4")
SWEEP = ("sweep", "s.toml", "--out", "new", "--workers", "1")

BAD = [
    Refusal("unknown-parameter", SWEEP, ("s.toml", 'parameters."body.mas"', "did you mean 'body.mass'"),
            setup=_edit('"body.mass"]', '"body.mas"]')),
    Refusal("range-min-above-max", SWEEP, ("s.toml", 'parameters."body.mass".range'),
            setup=_edit("relative = 0.1", "range = [0.6, 0.4]")),
    Refusal("normal-sd-zero", SWEEP, ("s.toml", 'parameters."body.mass".sd'),
            setup=_edit("relative = 0.1", 'distribution = "normal"\nsd = 0')),
    Refusal("normal-sd-negative", SWEEP, ("s.toml", 'parameters."body.mass".sd'),
            setup=_edit("relative = 0.1", 'distribution = "normal"\nsd = -0.01')),
    Refusal("normal-sd-relative-zero", SWEEP, ("s.toml", 'parameters."body.mass".sd_relative'),
            setup=_edit("relative = 0.1", 'distribution = "normal"\nsd_relative = 0')),
    Refusal("normal-sd-relative-negative", SWEEP, ("s.toml", 'parameters."body.mass".sd_relative'),
            setup=_edit("relative = 0.1", 'distribution = "normal"\nsd_relative = -0.1')),
    *[Refusal(f"samples-{i}", SWEEP, ("s.toml", "sweep.samples"), setup=_edit("samples = 8", f"samples = {v}"))
      for i, v in enumerate(("0", "-3", "2.5", '"ten"', "true"))],
    Refusal("unknown-sampler", SWEEP, ("s.toml", "sweep.sampler", "'sobel'", "did you mean 'sobol'"),
            setup=_edit('sampler = "sobol"', 'sampler = "sobel"')),
    Refusal("unknown-metric", SWEEP, ("s.toml", "requirement[0].metric", "'tracking.iae_deg'"),
            setup=_edit('metric = "tracking.iae_deg_s"', 'metric = "tracking.iae_deg"')),
    Refusal("missing-spec", SWEEP, ("s.toml", "no such")),
    Refusal("spec-is-a-folder", SWEEP, ("s.toml", "is a folder"), setup=_spec_folder),
    Refusal("toml-syntax", SWEEP, ("s.toml", "not valid TOML", "line 3"), setup=_edit("samples = 8", "samples = = 8")),
    Refusal("workers-zero", ("sweep", "s.toml", "--out", "new", "--workers", "0"), ("--workers", "positive integer"),
            code=2, setup=_SAME),
    Refusal("another-spec-s-table", ("sweep", "s.toml", "--out", "prev", "--workers", "1"),
            ("{tmp}/prev", "another sweep's results"), setup=_with_previous(_OTHER)),
    Refusal("another-spec-s-table-resume", ("sweep", "s.toml", "--out", "prev", "--workers", "1", "--resume"),
            ("{tmp}/prev", "another sweep's results"), setup=_with_previous(_OTHER)),
    Refusal("same-spec-without-resume", ("sweep", "s.toml", "--out", "prev", "--workers", "1"),
            ("{tmp}/prev", "already holds this sweep's results", "--resume"),
            setup=_with_previous(_SAME)),
]


@pytest.fixture
def previous(reference):
    _REFERENCE_OUT[:] = [reference[1]]
    return reference[1]


@pytest.mark.parametrize("case", BAD, ids=[c.id for c in BAD])
def test_bad_input_is_refused_in_one_line(case, tmp_path, previous):
    before = snapshot(previous)
    assert_refused(case, tmp_path)
    assert not (tmp_path / "new").exists()  # nothing was started
    assert snapshot(previous) == before


def test_unreachable_scheduler_is_refused_and_starts_no_sweep(tmp_path, previous):
    address = f"tcp://127.0.0.1:{_closed_port()}"
    case = Refusal("scheduler", ("sweep", "s.toml", "--out", "new", "--scheduler", address),
                   ("--scheduler", address, "cannot reach"), setup=_SAME)
    assert_refused(case, tmp_path)
    # Not even the output folder: a manifest left there would make the next try need --resume.
    assert not (tmp_path / "new").exists()


def test_rows_of_no_case_of_the_spec_are_refused_before_anything_flies(tmp_path):
    from lavctl import LavctlError, __version__
    from lavctl.exploration import load_spec
    from lavctl.exploration.table import open_table

    from .runner_fakes import FakeContext, fake_evaluate, make_cases

    (tmp_path / "s.toml").write_text(SPEC, encoding="utf-8")
    spec = load_spec(tmp_path / "s.toml")
    # A table of this spec's hash holding rows of other cases (written by hand, or by another lavctl).
    with open_table(tmp_path / "out", spec_hash=spec.spec_hash, spec_text=spec.text, lavctl_version=__version__,
                    resume=False) as table:
        table.append(fake_evaluate(FakeContext(), make_cases(3)))
    before = snapshot(tmp_path)
    with pytest.raises(LavctlError, match=r"out: 3 row\(s\) of the table are of no case of this spec"):
        run_sweep(spec, tmp_path / "out", resume=True, page=False)
    assert snapshot(tmp_path) == before  # nothing flown, nothing written


def test_an_implausible_model_value_is_warned_about_once_naming_the_model_file(tmp_path):
    from .conftest import PROTOTYPE

    text = PROTOTYPE.read_text(encoding="utf-8")
    old = 'unit = "mH"'
    assert text.count(old) == 2  # the yaw and the roll servo's coils
    (tmp_path / "uh.toml").write_text(text.replace(old, 'unit = "uH"'), encoding="utf-8")
    (tmp_path / "s.toml").write_text('[sweep]\nsamples = 2\nseed = 1\nallocation = "rule"\nmodel = "uh.toml"\n'
                                     '[[flight]]\npattern = 1\nduration = 0.2\n', encoding="utf-8")
    code, _, err = _cli(["sweep", str(tmp_path / "s.toml"), "--out", str(tmp_path / "out"), "--no-page",
                         "--workers", "2"])
    assert code == 0, err
    warned = [line for line in err.splitlines() if "inductance" in line]
    # Once per key, naming the user's file: the workers' copies (temporary files) used to warn again, with
    # Python's source line, three times per key.
    assert len(warned) == 2 and all(line.startswith(f"lavctl: warning: {tmp_path / 'uh.toml'}: servo.")
                                    for line in warned), err


def test_a_start_that_fails_before_any_case_leaves_no_table_to_resume(tmp_path, monkeypatch):
    from lavctl import LavctlError
    from lavctl.exploration import load_spec
    from lavctl.exploration import sweep as sweep_module

    def broken(context):
        raise LavctlError("the loop could not be built")  # a failure after the folder was made

    monkeypatch.setattr(sweep_module, "warm_cache", broken)
    (tmp_path / "s.toml").write_text(SPEC, encoding="utf-8")
    spec = load_spec(tmp_path / "s.toml")
    with pytest.raises(LavctlError, match="could not be built"):
        run_sweep(spec, tmp_path / "out", page=False)
    # Nothing left: the next start needs no --resume (it used to find table.json and refuse).
    assert not (tmp_path / "out").exists()
    (tmp_path / "kept").mkdir()  # a folder the user made is kept, emptied of what the start wrote
    with pytest.raises(LavctlError, match="could not be built"):
        run_sweep(spec, tmp_path / "kept", page=False)
    assert list((tmp_path / "kept").iterdir()) == []
