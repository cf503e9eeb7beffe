"""The results table: column types, parts and consolidation, refusals of a folder holding another table."""

from __future__ import annotations

import math

import numpy as np
import pyarrow as pa
import pytest

from lavctl import LavctlError
from lavctl.exploration.cases import METRICS, RESPONSE_POINTS, RESPONSES, no_responses
from lavctl.exploration.table import (numpy_columns, open_table, parameter_names, read_table, rows_to_table,
                                      table_metadata)

from .runner_fakes import SPEC_HASH, SPEC_TEXT, VERSION, FakeContext, fake_evaluate, make_cases


def _open(folder, resume=False, spec_hash=SPEC_HASH, version=VERSION):
    return open_table(folder, spec_hash=spec_hash, spec_text=SPEC_TEXT, lavctl_version=version, resume=resume)


@pytest.fixture(scope="module")
def rows():
    return fake_evaluate(FakeContext(), make_cases(12))


def test_columns_have_the_fixed_types_and_order(rows):
    table = rows_to_table(rows)
    assert table.column_names[:4] == ["key", "sample", "flight", "gain_set"]
    assert parameter_names(table) == ["body.mass", "servo.roll.kt"]
    assert table.column_names[-len(METRICS) - len(RESPONSES):] == list(METRICS) + list(RESPONSES)
    assert table.schema.field("sample").type == pa.int64()
    assert all(table.schema.field(n).type == pa.string() for n in ("key", "flight", "gain_set", "status", "message"))
    assert all(table.schema.field(n).type == pa.float64() for n in list(METRICS) + ["body.mass"])
    # The responses: float32 lists (attitude in deg needs no more), 2-D arrays of RESPONSE_POINTS per row.
    assert all(table.schema.field(n).type == pa.list_(pa.float32()) for n in RESPONSES)
    responses = numpy_columns(table, list(RESPONSES))
    assert all(responses[n].shape == (len(rows), RESPONSE_POINTS) for n in RESPONSES)
    assert np.allclose(responses["response.pitch_deg"], [r["response.pitch_deg"] for r in rows], rtol=1e-7,
                       atol=1e-6)  # float32: 7 digits
    not_flown = numpy_columns(rows_to_table([dict(rows[0], **no_responses())]), [RESPONSES[1]])[RESPONSES[1]]
    assert not_flown.shape == (1, RESPONSE_POINTS) and np.isnan(not_flown).all()
    cols = numpy_columns(table, ["sample", "body.mass", "status"])
    assert cols["sample"].dtype == np.int64 and cols["body.mass"].dtype == np.float64
    assert cols["status"].dtype == object and set(cols["status"]) <= {"ok", "envelope"}
    # Values go through unchanged: float64 in, float64 out.
    assert cols["body.mass"].tolist() == [r["body.mass"] for r in rows]


def test_a_row_with_a_bad_status_or_a_missing_metric_is_refused(rows):
    bad = dict(rows[0], status="fine")
    with pytest.raises(ValueError, match="status 'fine'"):
        rows_to_table([bad])
    missing = {k: v for k, v in rows[0].items() if k != METRICS[3]}
    with pytest.raises(ValueError, match=f"no column '{METRICS[3]}'"):
        rows_to_table([missing])
    short = dict(rows[0], **{RESPONSES[0]: [0.0] * (RESPONSE_POINTS - 1)})
    with pytest.raises(ValueError, match=f"'{RESPONSES[0]}' has {RESPONSE_POINTS - 1} samples, not {RESPONSE_POINTS}"):
        rows_to_table([short])
    with pytest.raises(ValueError, match=f"'{RESPONSES[1]}' is not a list of numbers"):
        rows_to_table([dict(rows[0], **{RESPONSES[1]: 3.0})])


def test_consolidation_keeps_each_case_once_in_a_fixed_order(tmp_path, rows):
    table = _open(tmp_path / "out")
    table.append(rows[:5])
    table.append(rows[:5])  # the same group again: a crash between its write and the bookkeeping
    table.append(rows[3:])  # overlapping another group
    assert len(list((tmp_path / "out" / "parts").iterdir())) == 2  # the same group replaces its own part
    path = table.consolidate()
    result = read_table(path)
    assert result.num_rows == len(rows)
    assert sorted(result.column("key").to_pylist()) == sorted(r["key"] for r in rows)
    order = list(zip(result.column("sample").to_pylist(), result.column("flight").to_pylist(),
                     result.column("gain_set").to_pylist()))
    assert order == sorted(order)
    assert not list((tmp_path / "out" / "parts").iterdir())  # folded into results.parquet
    assert table_metadata(result) == {"spec": SPEC_TEXT, "spec_hash": SPEC_HASH, "lavctl_version": VERSION}


def test_consolidated_file_is_byte_identical_whatever_the_order_cases_finished(tmp_path, rows):
    a = _open(tmp_path / "a")
    a.append(rows)
    b = _open(tmp_path / "b")
    for i in range(len(rows) - 1, -1, -3):
        b.append(rows[max(0, i - 2):i + 1])
    b.consolidate()
    b.append(rows[4:6])  # a second consolidation merges results.parquet with a duplicate part
    assert a.consolidate().read_bytes() == b.consolidate().read_bytes()


def test_nan_metrics_survive(tmp_path, rows):
    table = _open(tmp_path / "out")
    table.append(rows)
    result = numpy_columns(read_table(table.consolidate()), ["yaw.rise_time_s"])
    assert np.isnan(result["yaw.rise_time_s"]).all()
    assert all(math.isnan(r["yaw.rise_time_s"]) for r in rows)


def test_another_sweeps_table_is_refused_even_with_resume(tmp_path, rows):
    _open(tmp_path / "out").append(rows[:2])
    for resume in (False, True):
        with pytest.raises(LavctlError) as err:
            _open(tmp_path / "out", resume=resume, spec_hash="fedcba9876543210")
        msg = str(err.value)
        assert "\n" not in msg and str(tmp_path / "out") in msg
        assert SPEC_HASH in msg and "fedcba9876543210" in msg


def test_same_spec_without_resume_is_refused_and_resume_continues(tmp_path, rows):
    first = _open(tmp_path / "out")
    first.append(rows[:3])
    first.close()
    with pytest.raises(LavctlError, match="already holds this sweep's results; use --resume"):
        _open(tmp_path / "out")
    again = _open(tmp_path / "out", resume=True)
    assert again.finished_keys() == {r["key"] for r in rows[:3]}


def test_consolidated_table_alone_still_identifies_its_sweep(tmp_path, rows):
    table = _open(tmp_path / "out")
    table.append(rows)
    table.consolidate()
    table.close()
    (tmp_path / "out" / "table.json").unlink()
    with pytest.raises(LavctlError, match="another sweep's results"):
        _open(tmp_path / "out", resume=True, spec_hash="fedcba9876543210")
    assert len(_open(tmp_path / "out", resume=True).finished_keys()) == len(rows)


def test_another_lavctl_version_is_refused_on_resume(tmp_path, rows):
    _open(tmp_path / "out").append(rows[:1])
    with pytest.raises(LavctlError, match="lavctl 0.1.0, this is lavctl 9.9"):
        _open(tmp_path / "out", resume=True, version="9.9")


def test_a_folder_in_use_is_refused(tmp_path):
    held = _open(tmp_path / "out")
    with pytest.raises(LavctlError, match="in use by another running sweep"):
        _open(tmp_path / "out", resume=True)
    held.close()
    _open(tmp_path / "out", resume=True).close()


def test_an_unreadable_part_is_named(tmp_path, rows):
    table = _open(tmp_path / "out")
    part = table.append(rows[:2])
    table.close()
    part.write_bytes(part.read_bytes()[:40])  # cut, as a copy interrupted midway would leave it
    with pytest.raises(LavctlError) as err:
        _open(tmp_path / "out", resume=True)
    assert str(part) in str(err.value) and "\n" not in str(err.value)


def test_read_table_of_a_folder_merges_without_writing(tmp_path, rows):
    table = _open(tmp_path / "out")
    table.append(rows[:4])
    table.consolidate()
    table.append(rows[2:])
    merged = read_table(tmp_path / "out")
    assert merged.num_rows == len(rows)
    assert len(list((tmp_path / "out" / "parts").iterdir())) == 1  # nothing folded


def test_a_part_copied_from_another_sweep_is_refused_not_merged(tmp_path, rows):
    import shutil

    theirs = _open(tmp_path / "theirs", spec_hash="b" * 16)
    part = theirs.append(rows[:4])
    theirs.close()
    ours = _open(tmp_path / "ours")
    ours.append(rows[4:8])
    ours.close()
    # Same keys, another sweep: its rows once stood in for ours ("402 of 402 samples" for 400 cases).
    shutil.copy(part, tmp_path / "ours" / "parts" / "part-copied.parquet")
    with pytest.raises(LavctlError, match=r"part-copied\.parquet: holds another sweep's results \(spec hash b{16}, "
                                          rf"this spec's is {SPEC_HASH}\); remove it"):
        _open(tmp_path / "ours", resume=True)


def test_a_part_damaged_past_its_key_column_is_found_when_the_table_opens(tmp_path, rows):
    import pyarrow.parquet as pq

    table = _open(tmp_path / "out")
    part = table.append(rows[:6])
    table.close()
    meta = pq.ParquetFile(part).metadata.row_group(0)
    middle = meta.column(meta.num_columns // 2)  # a metric column's page: the key column still reads
    data = bytearray(part.read_bytes())
    for i in range(middle.data_page_offset + 5, middle.data_page_offset + middle.total_compressed_size - 2):
        data[i] ^= 0xFF
    part.write_bytes(bytes(data))
    assert len(pq.read_table(part, columns=["key"])) == 6
    # Found now, before any missing case flies, not at the consolidation after them.
    with pytest.raises(LavctlError, match=r"part-\w+\.parquet: not a readable results table .*; remove it to fly its "
                                          "cases again"):
        _open(tmp_path / "out", resume=True)
