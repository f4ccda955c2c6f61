"""Results files (``experiments/results/*.json``) and their Markdown tables.

One schema for every command that produces numbers for the docs (``bevpr.benchmark``,
``bevpr.reporting.table --json``, ``experiments/naive_baseline.py``)::

    {"bevpr_results": 1, "title": str, "command": str, "commit": str, "note": str,
     "rows": [{"label": str, "session": str, "seeds": [int, ...], "extra": {col: str},
               "metrics": {"R@1": {"value", "std", "k", "n", "wilson", "block", "radius_m"}, ...}}]}

``value`` is a recall in [0, 1] (the mean over seeds), ``std`` the standard deviation over seeds (None
for one seed), ``k``/``n`` the localized / evaluated queries (k the seed mean for several seeds),
``wilson`` the Wilson interval (one seed) and ``block`` the place-level bootstrap interval (over places,
and seeds when there are several), both 95%. Tables show the block interval.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from bevpr.data.files import read_json
from bevpr.reporting.run_files import atomic_write_text

SCHEMA_VERSION = 1
DEFAULT_COLUMNS = ("R@1", "R@5", "R@1%", "R@1_at_5m")
TABLE_NOTE = (
    "Recall in % of the evaluated queries, (k/n) localized / evaluated; [lo, hi]: 95% place-level "
    "bootstrap interval (10 m map cells; over seeds too when mean +- std over several seeds)."
)


class ResultsFileError(ValueError):
    """A results file that is missing or not in the bevpr results schema."""


# what "+dirty" looks at: the whole tree but the committed results files, which a benchmark or study rewrites
# as it runs (its code is still the commit's)
_CODE_PATHSPEC = ("--", ":(top)", ":(top,exclude)experiments/results")


def git_commit(cwd: Path | None = None) -> str:
    """Short commit of the working tree at ``cwd``, ``+dirty`` when tracked files other than those under
    experiments/results/ have uncommitted changes; ``unknown`` outside a git checkout."""
    try:
        c = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=cwd, check=True)
        d = subprocess.run(
            ["git", "status", "--porcelain", "-uno", *_CODE_PATHSPEC], capture_output=True, text=True, cwd=cwd
        )
        return c.stdout.strip() + ("+dirty" if d.stdout.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def results_doc(title: str, rows: list[dict], note: str = "", command: str | None = None) -> dict:
    return {
        "bevpr_results": SCHEMA_VERSION,
        "title": title,
        "command": command if command is not None else " ".join(sys.argv),
        "commit": git_commit(),
        "note": note,
        "rows": rows,
    }


def summary_rows(label: str, sessions: dict, extra: dict | None = None) -> list[dict]:
    """Results rows (one seed) from ``{session: {key: recall row}}`` (``<stage>_summary.json``'s sessions)."""
    return [
        {
            "label": label,
            "session": name,
            "seeds": [],
            "extra": dict(extra or {}),
            "metrics": {k: {**v, "std": None, "n_seeds": 1} for k, v in recalls.items()},
        }
        for name, recalls in sessions.items()
    ]


def write_results(path: Path, doc: dict) -> Path:
    atomic_write_text(Path(path), json.dumps(doc, indent=1, default=float) + "\n")
    return Path(path)


def read_results(path: Path) -> dict:
    """Read a results file; a clear error naming the file when it is missing or malformed."""
    path = Path(path)
    doc = read_json(path, "results file not found (write it with the command in its table's caption)", ResultsFileError)
    if not isinstance(doc, dict) or doc.get("bevpr_results") != SCHEMA_VERSION or not isinstance(doc.get("rows"), list):
        raise ResultsFileError(
            f"{path}: not a bevpr results file (expected 'bevpr_results': {SCHEMA_VERSION} and 'rows')"
        )
    return doc


def _pct(v) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{100 * v:.1f}"


def format_recall(m: dict | None) -> str:
    """``85.3 (87/102) [77.1, 90.9]`` for one seed; ``85.3 +- 1.2 (87.0/102, 3 seeds) [...]`` for several."""
    if not m:
        return "-"
    seeds = m.get("n_seeds", 1)
    head = _pct(m["value"]) if m.get("std") is None else f"{_pct(m['value'])} +- {_pct(m['std'])}"
    k = m["k"] if isinstance(m["k"], int) else f"{m['k']:.1f}"
    count = f"({k}/{m['n']})" if seeds == 1 else f"({k}/{m['n']}, {seeds} seeds)"
    iv = m.get("block")
    interval = f" [{_pct(iv[0])}, {_pct(iv[1])}]" if iv else ""
    return f"{head} {count}{interval}"


def _differs(rows: list[dict], a: str, b: str) -> bool:
    for r in rows:
        ma, mb = r["metrics"].get(a), r["metrics"].get(b)
        if ma and mb and (ma["value"] != mb["value"] or ma.get("n") != mb.get("n")):
            return True
    return False


def column_title(key: str) -> str:
    """``R@1_at_5m`` -> ``R@1 (5 m)``; other keys as they are."""
    head, _, tail = key.partition("_at_")
    return f"{head} ({tail[:-1]} m)" if tail.endswith("m") else key


def _cell(metrics: dict, col: str) -> str:
    if col == "R@1%" and "R@1%" in metrics and "R@1" in metrics and not _differs([{"metrics": metrics}], "R@1%", "R@1"):
        return "= R@1"
    return format_recall(metrics.get(col))


def markdown_table(doc: dict, columns: Sequence[str] = DEFAULT_COLUMNS, caption: bool = True) -> str:
    """A Markdown table of a results document: one row per (label, session), one column per recall
    (R@1% is left out where it equals R@1 on every row, i.e. when 1% of the database is one place, and
    reads "= R@1" on the rows where it does)."""
    rows = doc["rows"]
    cols = [c for c in columns if any(c in r["metrics"] for r in rows)]
    if "R@1%" in cols and not _differs(rows, "R@1%", "R@1"):
        cols.remove("R@1%")
    extra = list(dict.fromkeys(k for r in rows for k in (r.get("extra") or {})))
    head = ["model / run", "session", *extra, *[column_title(c) for c in cols]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["label"], r["session"], *[str((r.get("extra") or {}).get(k, "")) for k in extra]]
        cells += [_cell(r["metrics"], c) for c in cols]
        lines.append("| " + " | ".join(cells) + " |")
    if caption:
        radius = next((m.get("radius_m") for r in rows for m in r["metrics"].values() if m.get("radius_m")), None)
        lines.append("")
        text = TABLE_NOTE + (f" Revisit radius {radius:g} m." if radius else "")
        lines.append(f"{text} Commit `{doc.get('commit', '?')}`; command: `{doc.get('command', '?')}`.")
    return "\n".join(lines)
