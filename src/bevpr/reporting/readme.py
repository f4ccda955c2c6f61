"""``python -m bevpr.reporting.readme [README.md ...] [--check]``: regenerate the results tables of the
docs from the committed results files.

A generated table sits between two marker comments; the opening one names the results file (relative to
the document's folder) and, optionally, the columns::

    <!-- results: experiments/results/naive_baseline.json columns=R@1,R@5 -->
    (generated; do not edit)
    <!-- /results -->

Running it twice gives the same file; a missing or malformed results file is an error naming it and the
document; ``--check`` changes nothing and exits 1 when a document is out of date.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from bevpr.reporting.results import DEFAULT_COLUMNS, ResultsFileError, markdown_table, read_results
from bevpr.reporting.run_files import atomic_write_text

BLOCK = re.compile(r"(<!-- results: (?P<spec>[^>]*?) -->\n)(?P<body>.*?)(<!-- /results -->)", re.S)


def _render(spec: str, base: Path, doc_path: Path) -> str:
    parts = spec.split()
    if not parts:
        raise ResultsFileError(f"{doc_path}: a results marker names no results file")
    columns = list(DEFAULT_COLUMNS)
    for p in parts[1:]:
        key, _, val = p.partition("=")
        if key != "columns" or not val:
            raise ResultsFileError(f"{doc_path}: results marker option '{p}' (expected columns=R@1,R@5,...)")
        columns = val.split(",")
    try:
        doc = read_results(base / parts[0])
    except ResultsFileError as e:
        raise ResultsFileError(f"{doc_path}: {e}") from e
    return markdown_table(doc, columns) + "\n"


def regenerate(text: str, base: Path, doc_path: Path = Path("README.md")) -> str:
    """The document text with every results block re-rendered from its results file."""
    return BLOCK.sub(lambda m: m.group(1) + _render(m.group("spec"), base, doc_path) + m.group(4), text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("docs", nargs="*", type=Path, default=[Path("README.md")])
    ap.add_argument("--check", action="store_true", help="exit 1 when a document is out of date; change nothing")
    args = ap.parse_args(argv)
    stale = []
    for path in args.docs:
        if not path.is_file():
            print(f"bevpr.reporting.readme: {path}: no such document", file=sys.stderr)
            return 2
        text = path.read_text()
        try:
            new = regenerate(text, path.resolve().parent, path)
        except ResultsFileError as e:
            print(f"bevpr.reporting.readme: {e}", file=sys.stderr)
            return 2
        n = len(BLOCK.findall(text))
        if new != text:
            stale.append(path)
            if not args.check:
                atomic_write_text(path, new)
        print(f"{path}: {n} results table(s){' updated' if new != text and not args.check else ''}")
    if args.check and stale:
        print(f"out of date: {[str(p) for p in stale]} (run python -m bevpr.reporting.readme)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
