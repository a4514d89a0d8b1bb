"""Regenerated results/ against a git revision (or another folder): every metric equal, bit for bit.

A behaviour-preserving change must leave every number ``make reproduce`` writes exactly as it was.
:func:`compare_results` reads each file of :data:`FILES` from the fresh results folder and from a
git revision (``git show REF:results/FILE``) or a reference folder, parses it by type and compares
every value: CSV cells and JSON leaves as numbers (``float`` equality, NaN equal to NaN; the files
hold ``repr`` floats, so equal text is equal bits), Markdown line by line and table cell by table
cell, the numbers of each line and the text around them. Nothing is compared with a tolerance.

What is *not* compared, and why (:data:`RULES`):

* wall times, timestamps and rates derived from them (``wall_s``, ``real_time_factor``, keys named
  like ``*timestamp*``/``*_utc``): they measure the machine, not the code;
* benchmark lines (any Markdown line with ``µs``) and the bookkeeping of resumable studies
  (``in N s (M runs computed, K reused ...)``, the ``N s`` of a tuning run's wall time and the
  ``N evaluations`` of the gain study's wall-time-budgeted gradient run);
* the casmm version a study states in its header (``(casmm 0.4.0)``): a release changes it, not the
  numbers (the committed embedded_study.md says 0.1.0 since its numbers have not moved);
* the derivative-free (Nelder-Mead) baseline of the gain study: it runs for a fixed *wall time*,
  so its evaluations, gains and metrics depend on the machine's speed. Its rows of
  gain_study.csv (``case == "tuned-nelder-mead"``) and the lines of gain_study.md that come only
  from it are skipped; the gradient run it is compared with is compared in full.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["FILES", "RULES", "Rules", "Difference", "FileComparison", "compare_text", "compare_results",
           "read_git_file", "format_report"]

#: The files of results/ whose every metric must be unchanged (the issue's list plus gain_study.md and the
#: seeded sweep, whose numbers do not depend on the executor: checked local vs process pool).
FILES = ("table6.csv", "summary.json", "fidelity.md", "gain_study.csv", "gain_study.md", "embedded_study.md",
         "engine_validation.json", "sweep.md")

#: JSON keys / CSV columns that hold wall-clock measurements (never compared).
TIMING_KEYS = ("wall_s", "real_time_factor", "timestamp", "generated_utc", "elapsed_s")

#: Markdown fragments removed before comparing a line: the bookkeeping of a resumable study.
RUN_BOOKKEEPING = (r"in \d+(?:\.\d+)? s \(\d+ runs? computed, \d+ reused[^)]*\)",)

#: Markdown fragments removed before comparing a line: the package version a study's header names.
VERSION_STAMP = (r"\(casmm \d+\.\d+\.\d+[^)\s]*\)",)

#: Markdown lines skipped whole: benchmark timings.
BENCHMARK_LINES = (r"µs",)

#: The wall-time-limited derivative-free baseline of the gain study.
NELDER_MEAD_CASE = "tuned-nelder-mead"


@dataclass(frozen=True)
class Rules:
    """What one file does not compare (see the module docstring for why).

    Attributes
    ----------
    skip_keys : tuple of str
        JSON keys or CSV columns left out.
    skip_rows : dict
        CSV: ``{column: values}``; a row whose column has one of the values is left out.
    skip_lines : tuple of str
        Regular expressions; a text line matching one is left out.
    strip : tuple of str
        Regular expressions removed from each text line before comparing it.
    """

    skip_keys: tuple = TIMING_KEYS
    skip_rows: dict = field(default_factory=dict)
    skip_lines: tuple = BENCHMARK_LINES
    strip: tuple = RUN_BOOKKEEPING + VERSION_STAMP


#: Per-file rules; files not listed use ``Rules()``.
RULES = {
    "gain_study.csv": Rules(skip_rows={"case": (NELDER_MEAD_CASE,)}),
    # the tracking-synthesis bullet of the baseline, its table rows and failure reasons; the
    # per-case sub-step list keeps its other entries; the gradient bullet loses only its wall time
    "gain_study.md": Rules(skip_lines=BENCHMARK_LINES + (r"Nelder-Mead", re.escape(NELDER_MEAD_CASE)),
                           strip=RUN_BOOKKEEPING + VERSION_STAMP + (re.escape(NELDER_MEAD_CASE) + r" c\d+: \d+(?:, )?",
                                                    r"(?<=\)), \d+(?:\.\d+)? s(?=, \d+ evaluations)",
                                                    # the gradient run stops at its 150 s wall-time budget or
                                                    # at 80 iterations: after convergence, the number of its
                                                    # evaluations measures the machine (68, 67 and 54 on three
                                                    # runs with identical gains)
                                                    r"(?<=s\), )\d+ evaluations")),
}

_NUMBER = re.compile(r"(?<![A-Za-z_])(?:[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?inf(?:inity)?|nan)(?![A-Za-z_])",
                     re.IGNORECASE)


@dataclass(frozen=True)
class Difference:
    """One value that differs: where (row/key/line and column) and the two texts.

    Attributes
    ----------
    file : str
        File name in results/.
    where : str
        Row, key or line and column of the value.
    ref, new : str
        The committed (reference) and the regenerated text of the value.
    """

    file: str
    where: str
    ref: str
    new: str


@dataclass
class FileComparison:
    """The comparison of one file.

    Attributes
    ----------
    name : str
        File name in results/.
    values : int
        Numbers (and non-numeric cells or texts) compared.
    skipped : int
        Values, rows or lines left out by the file's :class:`Rules`.
    differences : list of Difference
        Empty when the file is unchanged.
    status : str
        ``"compared"``, ``"missing"`` (not in the new results) or ``"missing in reference"``.
    rtol : float
        Relative tolerance of a number (0: bit for bit, the default).
    max_rel : float
        The largest relative difference ``|a - b| / max(|a|, |b|)`` of the numbers compared, within
        the tolerance or not (0 when every number is equal).
    """

    name: str
    values: int = 0
    skipped: int = 0
    differences: list = field(default_factory=list)
    status: str = "compared"
    rtol: float = 0.0
    max_rel: float = 0.0

    @property
    def ok(self) -> bool:
        """True when the file was compared and no value differs beyond ``rtol``."""
        return self.status == "compared" and not self.differences


def _same_number(a: float, b: float, fc: FileComparison | None = None) -> bool:
    """Equal, both NaN, or (with ``fc.rtol`` > 0) within the relative tolerance; records ``fc.max_rel``."""
    if a == b or (math.isnan(a) and math.isnan(b)):
        return True
    if fc is None or not (math.isfinite(a) and math.isfinite(b)):
        return False
    rel = abs(a - b) / max(abs(a), abs(b))
    fc.max_rel = max(fc.max_rel, rel)
    return rel <= fc.rtol


def _as_number(text: str):
    try:
        return float(text)
    except (TypeError, ValueError):
        return None


def _compare_strings(fc: FileComparison, where: str, ref: str, new: str) -> None:
    """Numbers of two texts one by one, and the text around them (numbers replaced by ``#``)."""
    a, b = _as_number(ref.strip()), _as_number(new.strip())
    if a is not None and b is not None:
        fc.values += 1
        if not _same_number(a, b, fc):
            fc.differences.append(Difference(fc.name, where, ref.strip(), new.strip()))
        return
    na, nb = _NUMBER.findall(ref), _NUMBER.findall(new)
    sa, sb = _NUMBER.sub("#", ref).strip(), _NUMBER.sub("#", new).strip()
    fc.values += max(len(na), len(nb)) + (1 if sa else 0)
    if sa != sb or len(na) != len(nb):
        fc.differences.append(Difference(fc.name, where, ref.strip(), new.strip()))
        return
    for i, (x, y) in enumerate(zip(na, nb)):
        if not _same_number(float(x), float(y), fc):
            label = where if len(na) == 1 else f"{where}, number {i + 1}"
            fc.differences.append(Difference(fc.name, label, x, y))


def _compare_values(fc: FileComparison, where: str, ref, new, rules: Rules) -> None:
    """JSON values, recursively (dict keys must agree; timing keys are skipped)."""
    if isinstance(ref, dict) and isinstance(new, dict):
        for k in list(ref) + [k for k in new if k not in ref]:
            if k in rules.skip_keys:
                fc.skipped += 1
                continue
            if k not in ref or k not in new:
                fc.differences.append(Difference(fc.name, f"{where}/{k}", "absent" if k not in ref else "present",
                                                 "absent" if k not in new else "present"))
                continue
            _compare_values(fc, f"{where}/{k}", ref[k], new[k], rules)
    elif isinstance(ref, list) and isinstance(new, list):
        if len(ref) != len(new):
            fc.differences.append(Difference(fc.name, f"{where} (length)", str(len(ref)), str(len(new))))
        for i, (x, y) in enumerate(zip(ref, new)):
            _compare_values(fc, f"{where}[{i}]", x, y, rules)
    elif isinstance(ref, bool) or isinstance(new, bool) or ref is None or new is None:
        fc.values += 1
        if ref is not new and ref != new:
            fc.differences.append(Difference(fc.name, where, json.dumps(ref), json.dumps(new)))
    elif isinstance(ref, (int, float)) and isinstance(new, (int, float)):
        fc.values += 1
        if not _same_number(float(ref), float(new), fc):
            fc.differences.append(Difference(fc.name, where, repr(ref), repr(new)))
    elif isinstance(ref, str) and isinstance(new, str):
        _compare_strings(fc, where, ref, new)
    else:
        fc.values += 1
        fc.differences.append(Difference(fc.name, f"{where} (type)", type(ref).__name__, type(new).__name__))


def _compare_json(fc: FileComparison, ref: str, new: str, rules: Rules) -> None:
    _compare_values(fc, "", json.loads(ref), json.loads(new), rules)


def _csv_rows(text: str, rules: Rules, fc: FileComparison):
    rows = list(csv.DictReader(io.StringIO(text, newline="")))
    kept = [r for r in rows if not any(r.get(col) in vals for col, vals in rules.skip_rows.items())]
    fc.skipped += len(rows) - len(kept)
    return kept


def _compare_csv(fc: FileComparison, ref: str, new: str, rules: Rules) -> None:
    header_ref = next(csv.reader(io.StringIO(ref, newline="")), [])
    header_new = next(csv.reader(io.StringIO(new, newline="")), [])
    if header_ref != header_new:
        fc.differences.append(Difference(fc.name, "header", ",".join(header_ref), ",".join(header_new)))
        return
    rows_ref, rows_new = _csv_rows(ref, rules, fc), _csv_rows(new, rules, fc)
    if len(rows_ref) != len(rows_new):
        fc.differences.append(Difference(fc.name, "rows", str(len(rows_ref)), str(len(rows_new))))
    for i, (a, b) in enumerate(zip(rows_ref, rows_new)):
        label = f"row {i + 1} ({', '.join(str(a[c]) for c in header_ref[:2])})"
        for col in header_ref:
            if col in rules.skip_keys:
                fc.skipped += 1
                continue
            _compare_strings(fc, f"{label}, {col}", a[col] or "", b[col] or "")


def _text_lines(text: str, rules: Rules, fc: FileComparison) -> list:
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        for p in rules.strip:  # first the fragments, so a line keeps what does not match
            line, k = re.subn(p, "", line)
            fc.skipped += k
        if any(re.search(p, line) for p in rules.skip_lines):
            fc.skipped += 1
            continue
        if line.strip():
            out.append((n, line))
    return out


def _compare_markdown(fc: FileComparison, ref: str, new: str, rules: Rules) -> None:
    lines_ref, lines_new = _text_lines(ref, rules, fc), _text_lines(new, rules, fc)
    if len(lines_ref) != len(lines_new):
        fc.differences.append(Difference(fc.name, "lines compared", str(len(lines_ref)), str(len(lines_new))))
    header = None
    for (n, a), (_, b) in zip(lines_ref, lines_new):
        is_row = a.lstrip().startswith("|") and b.lstrip().startswith("|")
        if not is_row:
            header = None
            _compare_strings(fc, f"line {n}", a, b)
            continue
        cells_a, cells_b = a.strip().strip("|").split("|"), b.strip().strip("|").split("|")
        if header is None:
            header = [c.strip() for c in cells_a]
        if len(cells_a) != len(cells_b):
            fc.differences.append(Difference(fc.name, f"line {n} (cells)", a.strip(), b.strip()))
            continue
        for j, (x, y) in enumerate(zip(cells_a, cells_b)):
            col = header[j] if j < len(header) else str(j + 1)
            _compare_strings(fc, f"line {n}, column {col!r}", x, y)


def compare_text(name: str, ref: str, new: str, rules: Rules | None = None, rtol: float = 0.0) -> FileComparison:
    """Compare two versions of the results file ``name`` (its suffix chooses the parser).

    Parameters
    ----------
    name : str
        File name, e.g. ``"table6.csv"``; ``.csv``, ``.json`` and anything else as text/Markdown.
    ref, new : str
        The reference and the regenerated contents.
    rules : Rules, optional
        Default ``RULES.get(name, Rules())``.
    rtol : float
        Relative tolerance of the numbers (default 0, bit for bit; > 0 compares results made on
        another machine, whose round-off differs).
    """
    if not (isinstance(rtol, (int, float)) and math.isfinite(rtol) and 0 <= rtol < 1):
        raise ValueError(f"rtol: expected a relative tolerance in [0, 1), got {rtol!r}")
    rules = rules or RULES.get(name, Rules())
    fc = FileComparison(name, rtol=float(rtol))
    suffix = Path(name).suffix
    if suffix == ".json":
        _compare_json(fc, ref, new, rules)
    elif suffix == ".csv":
        _compare_csv(fc, ref, new, rules)
    else:
        _compare_markdown(fc, ref, new, rules)
    return fc


def read_git_file(repo, ref: str, path: str) -> str | None:
    """``git show REF:PATH`` in ``repo``, or None when the revision has no such file.

    Raises
    ------
    RuntimeError
        ``repo`` is not a git repository or ``ref`` is not a revision.
    """
    r = subprocess.run(["git", "-C", str(repo), "rev-parse", "--verify", "--quiet", f"{ref}^{{commit}}"],
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"git revision {ref!r} not found in {repo} ({r.stderr.strip() or 'not a revision'})")
    r = subprocess.run(["git", "-C", str(repo), "show", f"{ref}:{path}"], capture_output=True)
    return r.stdout.decode("utf-8") if r.returncode == 0 else None


def compare_results(results, ref: str = "HEAD", repo=".", files=FILES, against=None,
                    ref_dir: str = "results", rtol: float = 0.0) -> list:
    """Compare the files of ``results`` with a git revision or a reference folder.

    Parameters
    ----------
    results : str or Path
        The freshly regenerated folder.
    ref : str
        Git revision to compare with (``git show REF:<ref_dir>/FILE`` in ``repo``).
    repo : str or Path
        The git repository.
    files : sequence of str
        File names to compare (default :data:`FILES`).
    against : str or Path, optional
        A reference folder instead of a git revision (``ref`` and ``repo`` are then unused).
    ref_dir : str
        Folder of the files inside the repository.
    rtol : float
        Relative tolerance of the numbers (:func:`compare_text`; default 0, bit for bit).

    Returns
    -------
    list of FileComparison
        One per file, in ``files`` order.
    """
    results = Path(results)
    out = []
    for name in files:
        new_path = results / name
        new = new_path.read_text(encoding="utf-8") if new_path.is_file() else None
        if against is not None:
            ref_path = Path(against) / name
            old = ref_path.read_text(encoding="utf-8") if ref_path.is_file() else None
        else:
            old = read_git_file(repo, ref, f"{ref_dir}/{name}")
        if new is None or old is None:
            out.append(FileComparison(name, status="missing" if new is None else "missing in reference"))
            continue
        out.append(compare_text(name, old, new, rtol=rtol))
    return out


def format_report(comparisons, max_listed: int = 40) -> str:
    """A table of the files compared, values compared and differences, then the differences."""
    lines = ["| file | status | values compared | skipped | differences | largest relative difference |",
             "|---|---|---|---|---|---|"]
    for c in comparisons:
        lines.append(f"| {c.name} | {c.status} | {c.values} | {c.skipped} | {len(c.differences)} | {c.max_rel:.3g} |")
    total = sum(len(c.differences) for c in comparisons)
    bad = [c for c in comparisons if c.status != "compared"]
    lines.append("")
    lines.append(f"{sum(c.values for c in comparisons)} values in {len(comparisons) - len(bad)} files compared, "
                 f"{total} differences" + (f", {len(bad)} files missing" if bad else ""))
    diffs = [d for c in comparisons for d in c.differences]
    for d in diffs[:max_listed]:
        lines.append(f"  {d.file}: {d.where}: {d.ref!r} -> {d.new!r}")
    if len(diffs) > max_listed:
        lines.append(f"  ... and {len(diffs) - max_listed} more")
    return "\n".join(lines)
