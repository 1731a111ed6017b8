"""Reading delimited log files and reporting what is wrong with them, by row.

Everything here is file-format plumbing shared by the joint-log and tracker
readers: :func:`read_table` parses a delimited text file into a float table
(empty and ``nan`` cells become NaN) keeping the line number of every row;
:class:`LogIssue` and :class:`LogReport` collect what the readers find
(NaN rows, duplicated stamps, out-of-order rows, gaps, dropouts, truncated
lines, inferred units); :class:`LogError` refuses a file that cannot be used
and says what to fix.

Row numbers are 1-based line numbers of the file, as a text editor shows
them, comment and header lines included.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from flexpath.records import RecordError

logger = logging.getLogger(__name__)

__all__ = [
    "LogError",
    "LogIssue",
    "LogReport",
    "Table",
    "read_table",
    "format_rows",
    "SEPARATORS",
]

#: Separators that :func:`read_table` detects (``" "`` means any whitespace).
SEPARATORS: tuple[str, ...] = (",", ";", "\t", " ")

_NAN_CELLS = frozenset({"", "nan", "NaN", "NAN", "na", "NA", "n/a", "N/A", "-", "null", "NULL", "None"})

_NOTE_KINDS = frozenset({"unit", "jitter", "alignment"})

#: How many row numbers an issue keeps in :meth:`LogIssue.to_dict` (records' meta).
MAX_ROWS_IN_META: int = 20
#: How many issues :meth:`LogReport.to_dict` keeps (an HDF5 attribute holds at most 64 kB).
MAX_ISSUES_IN_META: int = 30


class LogError(RecordError):
    """A log file (joint log, tracker export, commands, mapping) cannot be used.

    The message names the file, the rows and what to fix.  ``report`` holds
    everything found in the file up to the refusal (may be None).
    """

    def __init__(self, message: str, *, report: "LogReport | None" = None) -> None:
        super().__init__(message)
        self.report = report


def format_rows(rows: Sequence[int], *, limit: int = 6, noun: str = "row") -> str:
    """``"row 7"``, ``"rows 7–9, 12"``, ``"rows 7–9, 12, … (40 rows)"``: compact row lists.

    ``noun`` names the unit (``"sample"`` for binary traces, ``"message"`` for bags).
    """
    rows = sorted(int(r) for r in rows)
    if not rows:
        return f"no {noun}s"
    runs: list[tuple[int, int]] = []
    for r in rows:
        if runs and r == runs[-1][1] + 1:
            runs[-1] = (runs[-1][0], r)
        else:
            runs.append((r, r))
    parts = [f"{a}" if a == b else f"{a}–{b}" for a, b in runs[:limit]]
    text = ", ".join(parts)
    if len(runs) > limit:
        text += f", … ({len(rows)} {noun}s)"
    word = noun if len(rows) == 1 else f"{noun}s"
    return f"{word} {text}"


@dataclass(frozen=True)
class LogIssue:
    """One finding in a log file.

    Attributes
    ----------
    kind : str
        ``"nan"`` (row with missing values), ``"duplicate"`` (repeated time
        stamp), ``"out_of_order"`` (time goes back a little; rows sorted),
        ``"time_jump"`` (time goes back a lot), ``"gap"`` (missing rows in
        the joint log), ``"dropout"`` (missing or invalid tracker samples),
        ``"truncated"`` (incomplete last line), ``"coverage"`` (the log does
        not cover the run), ``"unit"`` (a unit was inferred), ``"jitter"``,
        ``"alignment"``.
    rows : tuple of int
        Line numbers (1-based) concerned.
    message : str
        What was found and what was done about it (or what to fix).
    fatal : bool
        The file was refused because of it.
    """

    kind: str
    rows: tuple[int, ...]
    message: str
    fatal: bool = False

    @property
    def is_note(self) -> bool:
        """An inference (unit, jitter, alignment) rather than damage in the file."""
        return self.kind in _NOTE_KINDS and not self.fatal

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable summary (at most :data:`MAX_ROWS_IN_META` row numbers)."""
        return {"kind": self.kind, "rows": [int(r) for r in self.rows[:MAX_ROWS_IN_META]],
                "n_rows": len(self.rows), "message": self.message, "fatal": self.fatal}


@dataclass(frozen=True)
class LogReport:
    """Everything a reader found in one file.

    Attributes
    ----------
    file : str
        The file.
    n_rows : int
        Data rows read (after the header, without blank and comment lines).
    n_used : int
        Rows kept (valid samples).
    issues : tuple of LogIssue
        In the order found.
    info : dict
        Facts about the file: columns used, units, median rate …
        (JSON-serialisable).
    """

    file: str
    n_rows: int
    n_used: int
    issues: tuple[LogIssue, ...] = ()
    info: dict[str, Any] = field(default_factory=dict)

    def of_kind(self, kind: str) -> tuple[LogIssue, ...]:
        """The issues of one kind."""
        return tuple(i for i in self.issues if i.kind == kind)

    @property
    def fatal(self) -> tuple[LogIssue, ...]:
        """The issues that made the file unusable."""
        return tuple(i for i in self.issues if i.fatal)

    def lines(self) -> list[str]:
        """One line per issue, ``"<file>: <message>"``."""
        return [f"{Path(self.file).name}: {i.message}" for i in self.issues]

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable summary for a record's ``meta``."""
        return {"file": Path(self.file).name, "n_rows": self.n_rows, "n_used": self.n_used,
                "n_issues": len(self.issues), "issues": [i.to_dict() for i in self.issues[:MAX_ISSUES_IN_META]],
                **self.info}


class _Issues:
    """Collects issues while a reader works; refuses with all of them."""

    def __init__(self, file: Path, issues: Iterable[LogIssue] = ()) -> None:
        self.file = file
        self.items: list[LogIssue] = list(issues)

    def add(self, kind: str, rows: Iterable[int], message: str, *, fatal: bool = False) -> LogIssue:
        issue = LogIssue(kind=kind, rows=tuple(int(r) for r in rows), message=message, fatal=fatal)
        self.items.append(issue)
        # the report carries the findings; callers show them (the CLI prints every line)
        logger.log(logging.DEBUG if fatal else logging.INFO, "%s: %s", self.file.name, message)
        return issue

    def report(self, n_rows: int, n_used: int, info: dict[str, Any] | None = None) -> LogReport:
        return LogReport(file=str(self.file), n_rows=n_rows, n_used=n_used, issues=tuple(self.items),
                         info=dict(info or {}))

    def refuse(self, kind: str, rows: Iterable[int], message: str, *, n_rows: int = 0,
               info: dict[str, Any] | None = None) -> LogError:
        """Record a fatal issue; return the :class:`LogError` to raise."""
        self.add(kind, rows, message, fatal=True)
        return LogError(f"{self.file}: {message}", report=self.report(n_rows, 0, info))


@dataclass(frozen=True)
class Table:
    """A delimited text file as numbers.

    Attributes
    ----------
    file : pathlib.Path
    header : tuple of str
        Column names (``"1"``, ``"2"`` … for files without a header).
    values : (n, c) ndarray
        Cells as float64; NaN for empty or ``nan``/``NA``/``-`` cells.
    rows : (n,) ndarray of int
        Line number (1-based) of each row.
    issues : tuple of LogIssue
        Found while parsing (an incomplete last line).
    """

    file: Path
    header: tuple[str, ...]
    values: np.ndarray
    rows: np.ndarray
    issues: tuple[LogIssue, ...] = ()

    @property
    def n(self) -> int:
        return int(self.values.shape[0])


def read_log_text(path: Path) -> str:
    """A log file's text: UTF-8 (with or without a BOM), else Latin-1 (controllers' exports).

    Raises
    ------
    FileNotFoundError
        No such file.
    """
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    raw = path.read_bytes()
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


def _detect_separator(line: str, decimal: str) -> str:
    counts = {sep: line.count(sep) for sep in (",", ";", "\t")}
    if decimal == ",":
        counts.pop(",")
    best = max(counts, key=lambda s: counts[s])
    return best if counts[best] > 0 else " "


def _split(line: str, separator: str) -> list[str]:
    cells = line.split() if separator == " " else line.split(separator)
    return [c.strip().strip('"').strip("'").strip() for c in cells]


def read_table(
    file: str | os.PathLike[str],
    *,
    separator: str | None = None,
    decimal: str = ".",
    skip_rows: int = 0,
    header: bool = True,
    comment: str = "#",
) -> Table:
    """Parse a delimited text file into a float table with line numbers.

    Parameters
    ----------
    file : str or PathLike
        The file (UTF-8, a byte-order mark is accepted; Latin-1 as fallback).
    separator : str, optional
        ``","``, ``";"``, ``"\\t"`` or ``" "`` (any whitespace); default:
        detected from the header line.
    decimal : {".", ","}
        Decimal mark of the numbers.
    skip_rows : int
        Lines to skip before the header (a preamble without ``#``).
    header : bool
        The first line (after ``skip_rows`` and comments) names the columns.
    comment : str
        Lines starting with it are skipped anywhere in the file.

    Returns
    -------
    Table

    Raises
    ------
    FileNotFoundError
        No such file.
    LogError
        Empty file, repeated column names, a row with the wrong number of
        cells (except an incomplete *last* line, which is dropped and
        reported), or a cell that is not a number — naming row and column.
    """
    path = Path(file)
    text = read_log_text(path)
    if decimal not in (".", ","):
        raise LogError(f"{path}: decimal mark {decimal!r} is not supported; use '.' or ','")
    lines = text.splitlines()
    numbered = [(i + 1, ln) for i, ln in enumerate(lines) if i >= skip_rows]
    numbered = [(i, ln) for i, ln in numbered if ln.strip() and not ln.lstrip().startswith(comment)]
    if not numbered:
        raise LogError(f"{path}: no data (the file is empty or holds only comments)")
    first_no, first = numbered[0]
    sep = separator if separator is not None else _detect_separator(first, decimal)
    if sep not in SEPARATORS:
        raise LogError(f"{path}: separator {sep!r} is not supported; use one of "
                       f"{', '.join(repr(s) for s in SEPARATORS)}")
    if header:
        names = tuple(_split(first, sep))
        body = numbered[1:]
        lowered = [n.lower() for n in names]
        for i, name in enumerate(lowered):
            if name and lowered.index(name) != i:
                raise LogError(f"{path}: row {first_no}: column {names[i]!r} appears twice in the header; "
                               "rename one of them or select columns by number in the mapping file")
    else:
        names = tuple(str(i + 1) for i in range(len(_split(first, sep))))
        body = numbered
    width = len(names)
    values = np.full((len(body), width), np.nan)
    row_numbers = np.zeros(len(body), dtype=int)
    issues: list[LogIssue] = []
    kept = 0
    for pos, (row_no, line) in enumerate(body):
        cells = _split(line, sep)
        if len(cells) != width:
            if pos == len(body) - 1 and len(cells) < width:
                msg = (f"row {row_no}: last line has {len(cells)} of {width} values (file cut off while "
                       "writing?); dropped")
                issues.append(LogIssue("truncated", (row_no,), msg))
                logger.info("%s: %s", path.name, msg)
                continue
            raise LogError(
                f"{path}: row {row_no} has {len(cells)} values but the header has {width} columns "
                f"({', '.join(names)}); check the separator (found {sep!r}; set 'separator' in the "
                "mapping file) or repair the row"
            )
        for c, cell in enumerate(cells):
            if cell in _NAN_CELLS:
                continue
            try:
                values[kept, c] = float(cell.replace(",", ".") if decimal == "," else cell)
            except ValueError:
                hint = (" (decimal comma? set decimal = \",\" in the mapping file)"
                        if decimal == "." and "," in cell else "")
                raise LogError(f"{path}: row {row_no}, column {names[c]!r}: {cell!r} is not a number{hint}") from None
        row_numbers[kept] = row_no
        kept += 1
    return Table(file=path, header=names, values=values[:kept], rows=row_numbers[:kept], issues=tuple(issues))
