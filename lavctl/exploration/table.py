"""The results table of a sweep: one row per case, written as cases finish, resumable after any interruption.

An output folder holds:

- ``table.json``: which sweep the folder belongs to (its spec's hash and text, the lavctl version), written
  once when the table is created;
- ``parts/part-<hash>.parquet``: one Parquet file per finished group of cases, each written to a temporary
  name and renamed into place, so a process killed at any instant leaves only whole parts;
- ``results.parquet``: the consolidated table (:meth:`ResultsTable.consolidate`), every row once, in a fixed
  order, with the spec in its metadata. Consolidation folds the parts into it and then removes them.

A case is finished when its key is in ``results.parquet`` or in a part; a resumed sweep flies only the others.
A case written twice (a part committed just before a crash and recomputed, a Dask task run on two workers)
appears once in the consolidated table: rows are deduplicated by key.

No creation time is stored anywhere in the Parquet files: two runs of one spec give byte-identical
``results.parquet`` files, whatever the order in which their cases finished or how often they were
interrupted. The manifest ``table.json`` holds no time either.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from .. import fileio
from ..errors import LavctlError
from .cases import METRICS, RESPONSE_POINTS, RESPONSES, STATUSES

__all__ = ["RESULTS_NAME", "MANIFEST_NAME", "PARTS_NAME", "LOCK_NAME", "TABLE_FORMAT", "LEADING", "TRAILING",
    "SORT_KEYS", "ResultsTable", "open_table", "column_order", "rows_to_table", "merge_tables", "read_table",
    "table_metadata", "numpy_columns", "parameter_names"]

RESULTS_NAME = "results.parquet"
MANIFEST_NAME = "table.json"
PARTS_NAME = "parts"
LOCK_NAME = ".table.lock"
#: Bumped when the layout or the columns change incompatibly; a folder of another format is refused.
TABLE_FORMAT = 2

#: Columns every row has, in table order, before the varied parameters (str, except ``sample``).
LEADING = ("key", "sample", "flight", "gain_set")
#: Columns after the varied parameters and before the metrics.
TRAILING = ("status", "message")
_STRINGS = frozenset(("key", "flight", "gain_set", "status", "message"))
_LISTS = frozenset(RESPONSES)
_FIXED = frozenset(LEADING) | frozenset(TRAILING) | frozenset(METRICS) | _LISTS
#: The consolidated table's row order: by sample, then flight and gain set; the key breaks any tie.
SORT_KEYS = (("sample", "ascending"), ("flight", "ascending"), ("gain_set", "ascending"), ("key", "ascending"))

_META_SPEC = b"lavctl.spec"
_META_HASH = b"lavctl.spec_hash"
_META_VERSION = b"lavctl.version"
_META_FORMAT = b"lavctl.table_format"


class ResultsTable:
    """A sweep's results table in an output folder; get one with :func:`open_table`.

    It holds an exclusive lock on the folder while open (:meth:`close`, or use it as a context manager), so
    two sweeps cannot write one folder at once.

    Attributes
    ----------
    folder : pathlib.Path
    spec_hash, spec_text, lavctl_version : str
        Stored in the metadata of every Parquet file the table writes.
    """

    def __init__(self, folder: Path, spec_hash: str, spec_text: str, lavctl_version: str, lock_fd: int, *,
                 created: bool = False, made_folder: bool = False):
        self.folder = folder
        #: Whether this open wrote the manifest, and made the folder (see :meth:`discard_if_empty`).
        self.created, self.made_folder = created, made_folder
        self.spec_hash = spec_hash
        self.spec_text = spec_text
        self.lavctl_version = lavctl_version
        self._lock_fd = -1
        self._finished = _keys_in(self._files(), spec_hash)
        self._lock_fd = lock_fd  # owned from here on: open_table closes it if we fail before

    # --- paths -------------------------------------------------------------------------------------

    @property
    def results_path(self) -> Path:
        return self.folder / RESULTS_NAME

    @property
    def parts_folder(self) -> Path:
        return self.folder / PARTS_NAME

    def _parts(self) -> list[Path]:
        return sorted(self.parts_folder.glob("part-*.parquet"))

    def _files(self) -> list[Path]:
        """Every file holding rows, the consolidated table first (its rows win over a part's duplicates)."""
        files = [self.results_path] if self.results_path.exists() else []
        return files + self._parts()

    # --- rows --------------------------------------------------------------------------------------

    def finished_keys(self) -> set[str]:
        """Keys of the cases that have a row in the table (consolidated or in a part)."""
        return set(self._finished)

    def append(self, rows: list[dict]) -> Path | None:
        """Write one finished group of case rows as a part, atomically; returns the part (None for no rows).

        The part's name is a hash of its keys, so the same group written twice replaces itself.
        """
        if not rows:
            return None
        table = rows_to_table(rows, self._metadata())
        keys = "\n".join(sorted(table.column("key").to_pylist()))
        path = self.parts_folder / f"part-{hashlib.sha256(keys.encode()).hexdigest()[:16]}.parquet"
        with fileio.atomic_path(path) as tmp:
            _write(table, tmp)
        self._finished.update(table.column("key").to_pylist())
        return path

    def consolidate(self) -> Path:
        """Fold the parts into ``results.parquet`` (every key once, rows in :data:`SORT_KEYS` order); returns it.

        The file is written even after a signal has cancelled the command's commits
        (:func:`lavctl.fileio.cancel_commits`): it holds only rows of whole parts, and a Ctrl-C must keep
        every finished case in the table. The parts are removed once it is in place; a kill in between
        leaves duplicates that the next consolidation drops.
        """
        files = self._files()
        tables = [_read(path) for path in files]
        table = merge_tables(tables, self._metadata())
        _replace_whole(self.results_path, table)
        for path in files:
            if path != self.results_path:
                path.unlink(missing_ok=True)
        return self.results_path

    def _metadata(self) -> dict[bytes, bytes]:
        return {_META_SPEC: self.spec_text.encode(), _META_HASH: self.spec_hash.encode(),
                _META_VERSION: self.lavctl_version.encode(), _META_FORMAT: str(TABLE_FORMAT).encode()}

    # --- lifetime ----------------------------------------------------------------------------------

    def discard_if_empty(self) -> bool:
        """Remove what this open created when no case has finished (a start that failed); whether it did.

        A failed first start used to leave ``table.json``, so that the next try needed ``--resume``.
        """
        if not self.created or self._finished or self._parts() or self.results_path.exists():
            return False
        for name in (MANIFEST_NAME, LOCK_NAME):
            (self.folder / name).unlink(missing_ok=True)
        fileio.remove_path(self.parts_folder)
        if self.made_folder:
            try:
                self.folder.rmdir()
            except OSError:  # something else was put there meanwhile: left as it is
                pass
        return True

    def close(self) -> None:
        """Release the folder's lock (the files stay)."""
        if self._lock_fd >= 0:
            os.close(self._lock_fd)
            self._lock_fd = -1

    def __enter__(self) -> ResultsTable:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        self.close()


def open_table(folder, *, spec_hash: str, spec_text: str, lavctl_version: str, resume: bool) -> ResultsTable:
    """Open the results table of a sweep in ``folder``, creating the folder and table if need be.

    Parameters
    ----------
    folder : str or os.PathLike
        The sweep's output folder (``--out``); its parent must exist.
    spec_hash : str
        The sweep spec's hash: a folder holding another spec's table is always refused.
    spec_text : str
        The spec as the user wrote it, kept in the table's metadata.
    lavctl_version : str
    resume : bool
        True (``--resume``) to continue this spec's table; without it an existing table is refused.

    Raises
    ------
    LavctlError
        One line naming the folder: another sweep's table, this sweep's table without ``resume``, a table of
        another lavctl version or format, a folder in use by another sweep, an unreadable table.
    """
    folder = Path(os.path.realpath(folder))
    made = not folder.exists()
    folder.mkdir(mode=fileio.dir_mode(), exist_ok=True)
    lock_fd = _lock(folder)
    try:
        stored = _stored_identity(folder)
        created = stored is None
        if stored is None:
            manifest = {"table_format": TABLE_FORMAT, "spec_hash": spec_hash, "lavctl_version": lavctl_version,
                        "spec": spec_text}
            with fileio.atomic_path(folder / MANIFEST_NAME) as tmp:
                tmp.write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
        else:
            _check_identity(folder, stored, spec_hash, lavctl_version, resume)
        (folder / PARTS_NAME).mkdir(mode=fileio.dir_mode(), exist_ok=True)
        fileio.sweep_stale(folder / PARTS_NAME)
        fileio.sweep_stale(folder, RESULTS_NAME)
        return ResultsTable(folder, spec_hash, spec_text, lavctl_version, lock_fd, created=created, made_folder=made)
    except BaseException:
        os.close(lock_fd)
        raise


def _lock(folder: Path) -> int:
    fd = os.open(folder / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, fileio.file_mode())
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise LavctlError(f"{folder}: is in use by another running sweep; wait for it or name another --out") \
            from None
    return fd


def _stored_identity(folder: Path) -> dict | None:
    """The manifest of the table in ``folder``, or that of its consolidated table's metadata; None if none."""
    manifest = folder / MANIFEST_NAME
    if manifest.exists():
        try:
            doc = json.loads(manifest.read_text(encoding="utf-8"))
            return {"table_format": int(doc["table_format"]), "spec_hash": str(doc["spec_hash"]),
                    "lavctl_version": str(doc["lavctl_version"])}
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise LavctlError(f"{manifest}: not a lavctl results table's manifest ({exc}); name another --out") \
                from None
    results = folder / RESULTS_NAME
    if results.exists():
        meta = _read(results).schema.metadata or {}
        if _META_HASH not in meta:
            raise LavctlError(f"{results}: a Parquet file that is not a lavctl results table; name another --out")
        return {"table_format": int(meta.get(_META_FORMAT, b"0")), "spec_hash": meta[_META_HASH].decode(),
                "lavctl_version": meta.get(_META_VERSION, b"").decode()}
    if any((folder / PARTS_NAME).glob("part-*.parquet")):
        raise LavctlError(f"{folder}: holds results parts without {MANIFEST_NAME}; name another --out")
    return None


def _check_identity(folder: Path, stored: dict, spec_hash: str, lavctl_version: str, resume: bool) -> None:
    if stored["table_format"] != TABLE_FORMAT:
        raise LavctlError(f"{folder}: holds a results table of format {stored['table_format']}, this lavctl "
                          f"writes format {TABLE_FORMAT}; name another --out")
    if stored["spec_hash"] != spec_hash:
        raise LavctlError(f"{folder}: holds another sweep's results (spec hash {stored['spec_hash']}, this spec's "
                          f"is {spec_hash}); name another --out")
    if not resume:
        raise LavctlError(f"{folder}: already holds this sweep's results; use --resume to continue or another --out")
    if stored["lavctl_version"] != lavctl_version:
        # Rows of two versions in one table would not be comparable (the models may differ).
        raise LavctlError(f"{folder}: holds results of lavctl {stored['lavctl_version']}, this is lavctl "
                          f"{lavctl_version}; resume with that version or name another --out")


# --- rows and Arrow tables -------------------------------------------------------------------------

def column_order(names) -> list[str]:
    """The table's column order: :data:`LEADING`, the varied parameters sorted, :data:`TRAILING`, METRICS,
    the responses."""
    fixed = _FIXED
    return list(LEADING) + sorted(n for n in names if n not in fixed) + list(TRAILING) + list(METRICS) + \
        list(RESPONSES)


def _type(name: str) -> pa.DataType:
    if name in _STRINGS:
        return pa.string()
    if name in _LISTS:
        return pa.list_(pa.float32())
    return pa.int64() if name == "sample" else pa.float64()


def _response(value, key: str, name: str) -> list[float]:
    try:
        values = [float(v) for v in value]
    except (TypeError, ValueError):
        raise ValueError(f"case {key}: column {name!r} is not a list of numbers") from None
    if len(values) != RESPONSE_POINTS:
        raise ValueError(f"case {key}: column {name!r} has {len(values)} samples, not {RESPONSE_POINTS}")
    return values


def _float(value, key: str, name: str) -> float:
    if value is None:
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"case {key}: column {name!r} is {value!r}, not a number") from None


def rows_to_table(rows: list[dict], metadata: dict | None = None) -> pa.Table:
    """Case rows (dicts, see :mod:`lavctl.exploration.cases`) as an Arrow table with the fixed column types.

    str columns for key, flight, gain set, status and message, int64 for the sample, float64 for the
    varied parameters (SI) and the metrics (None becomes NaN), float32 lists of RESPONSE_POINTS for the
    responses. A row lacking a column others have gets NaN
    there (a parameter) or is refused (a required column).

    Raises
    ------
    ValueError
        A row without a required column, with a status not in STATUSES or a value of the wrong type: a bug in
        the evaluator, named by the case's key and the column.
    """
    names = column_order({n for row in rows for n in row})
    columns = {n: [] for n in names}
    required = _FIXED
    for row in rows:
        key = row.get("key", "?")
        for name in names:
            if name not in row and name in required:
                raise ValueError(f"case {key}: row has no column {name!r}")
            value = row.get(name)
            if name in _STRINGS:
                if not isinstance(value, str):
                    raise ValueError(f"case {key}: column {name!r} is {value!r}, not a string")
                if name == "status" and value not in STATUSES:
                    raise ValueError(f"case {key}: status {value!r} is not one of {', '.join(STATUSES)}")
            elif name in _LISTS:
                value = _response(value, key, name)
            elif name == "sample":
                if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                    raise ValueError(f"case {key}: column 'sample' is {value!r}, not an integer")
                value = int(value)
            else:
                value = _float(value, key, name)
            columns[name].append(value)
    schema = pa.schema([pa.field(n, _type(n), nullable=False) for n in names], metadata=metadata)
    return pa.table({n: pa.array(columns[n], type=_type(n)) for n in names}, schema=schema)


def merge_tables(tables: list[pa.Table], metadata: dict | None = None) -> pa.Table:
    """One table from several: the union of their columns (a missing parameter is NaN), each key once (its
    first row, in the order given), sorted by :data:`SORT_KEYS`."""
    names = column_order({n for t in tables for n in t.column_names})
    schema = pa.schema([pa.field(n, _type(n), nullable=False) for n in names], metadata=metadata)
    if not tables:
        return schema.empty_table()
    aligned = []
    for t in tables:
        cols = []
        for n in names:
            if n in t.column_names:
                cols.append(t.column(n).cast(_type(n)))
            elif _type(n) == pa.float64():
                cols.append(pa.array(np.full(t.num_rows, np.nan)))
            else:
                raise ValueError(f"a results part has no column {n!r}")
        aligned.append(pa.table(cols, schema=schema))
    table = pa.concat_tables(aligned).combine_chunks()
    keys = np.asarray(table.column("key").to_pylist(), dtype=object)
    if len(keys):
        _, first = np.unique(keys, return_index=True)
        table = table.take(pa.array(np.sort(first)))
    table = table.take(pc.sort_indices(table, sort_keys=list(SORT_KEYS)))
    return table.combine_chunks().replace_schema_metadata(metadata)


def _write(table: pa.Table, path) -> None:
    # One row group, no page index or time: the bytes depend on the rows and the metadata only.
    pq.write_table(table, path, compression="zstd", row_group_size=max(1, table.num_rows))


def _read(path: Path) -> pa.Table:
    try:
        return pq.read_table(path)
    except (OSError, pa.ArrowException) as exc:
        raise LavctlError(f"{path}: not a readable results table ({' '.join(str(exc).split())}); "
                          "remove it to fly its cases again") from None


def _keys_in(files: list[Path], spec_hash: str) -> set[str]:
    """The case keys the files hold, each file checked to be of this sweep (its spec hash) first.

    A part copied from another sweep's folder would otherwise add its rows, or stand in for this
    sweep's cases that share its keys (the key names a gain set by its label, not its gains).
    """
    keys: set[str] = set()
    for path in files:
        try:
            theirs = (pq.read_schema(path).metadata or {}).get(_META_HASH, b"").decode()
            if theirs != spec_hash:
                raise LavctlError(f"{path}: holds another sweep's results (spec hash {theirs or 'none'}, this "
                                  f"spec's is {spec_hash}); remove it to fly its cases here")
            # A part is read whole (parts are small): one damaged past its key column is found now,
            # not when the table is consolidated after every missing case has flown.
            columns = None if path.parent.name == PARTS_NAME else ["key"]
            keys.update(pq.read_table(path, columns=columns).column("key").to_pylist())
        except (OSError, pa.ArrowException, KeyError, UnicodeDecodeError) as exc:
            raise LavctlError(f"{path}: not a readable results table ({' '.join(str(exc).split())}); "
                              "remove it to fly its cases again") from None
    return keys


def _replace_whole(target: Path, table: pa.Table) -> None:
    """Write ``table`` to a temporary beside ``target`` and rename it into place (not cancelled by a signal)."""
    fileio.sweep_stale(target.parent, target.name)
    fd, tmp = tempfile.mkstemp(prefix=fileio.temp_prefix(target.name), suffix=".tmp", dir=target.parent)
    os.close(fd)
    try:
        os.chmod(tmp, fileio.file_mode())
        _write(table, tmp)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# --- reading ----------------------------------------------------------------------------------------

def read_table(path) -> pa.Table:
    """A results table: ``results.parquet`` (a file), or an output folder (its consolidated table and parts,
    merged as :meth:`ResultsTable.consolidate` would, without writing anything).

    Raises
    ------
    LavctlError
        One line naming the file that cannot be read.
    """
    path = Path(path)
    if path.is_dir():
        files = ([path / RESULTS_NAME] if (path / RESULTS_NAME).exists() else []) + sorted(
            (path / PARTS_NAME).glob("part-*.parquet"))
        if not files:
            raise LavctlError(f"{path}: holds no results table ({RESULTS_NAME} or {PARTS_NAME}/)")
        tables = [_read(f) for f in files]
        return merge_tables(tables, tables[0].schema.metadata)
    if not path.exists():
        raise LavctlError(f"{path}: no such results table")
    return _read(path)


def table_metadata(table: pa.Table) -> dict[str, str]:
    """The table's lavctl metadata: ``spec``, ``spec_hash``, ``lavctl_version`` (empty strings where absent)."""
    meta = table.schema.metadata or {}
    return {"spec": meta.get(_META_SPEC, b"").decode(), "spec_hash": meta.get(_META_HASH, b"").decode(),
            "lavctl_version": meta.get(_META_VERSION, b"").decode()}


def numpy_columns(table: pa.Table, names=None) -> dict[str, np.ndarray]:
    """Columns as numpy arrays: float64 (metrics, parameters, SI), int64 (sample), object arrays of str, and
    float64 arrays of shape (rows, RESPONSE_POINTS) for the responses."""
    out = {}
    for name in (table.column_names if names is None else names):
        col = table.column(name)
        if pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
            out[name] = np.asarray(col.to_pylist(), dtype=object)
        elif pa.types.is_list(col.type):  # a response: (rows, RESPONSE_POINTS)
            out[name] = np.asarray(col.to_pylist(), dtype=float).reshape(len(col), RESPONSE_POINTS)
        else:
            out[name] = col.to_numpy()
    return out


def parameter_names(table: pa.Table) -> list[str]:
    """The varied parameters' columns of a results table (neither the fixed columns nor a metric)."""
    return [n for n in table.column_names if n not in _FIXED]
