"""``python -m bevpr.reporting.table [outputs/train ...]``: a Markdown table of the runs under the given
folders (every folder holding ``test_metrics.json``), with their config choices and wall time.

Columns: run, encoder, backbone, aggregator, fusion, seed, epochs, val/R@1, test R@1 / R@5 / R@1% and
R@1 at 5 and 20 m, yaw error median (degrees), data-wait share.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import yaml

COLUMNS = ["test/R@1", "test/R@5", "test/R@1%", "test/R@1_at_5m", "test/R@1_at_20m", "test/yaw_err_p50"]


def _short(target: str | None) -> str:
    return "none" if not target else str(target).rsplit(".", 1)[-1]


def collect(roots: list[Path]) -> list[dict]:
    rows = []
    for root in roots:
        for mf in sorted(Path(root).rglob("test_metrics.json")):
            run = mf.parent
            m = json.loads(mf.read_text())
            cfg = yaml.safe_load((run / "config.yaml").read_text()) if (run / "config.yaml").is_file() else {}
            wait = json.loads((run / "data_wait.json").read_text()) if (run / "data_wait.json").is_file() else {}
            rows.append(
                {
                    "run": str(run),
                    "encoder": _short(cfg.get("encoder", {}).get("_target_")),
                    "backbone": cfg.get("backbone", {}).get("name", "?"),
                    "aggregator": _short(cfg.get("aggregator", {}).get("_target_")),
                    "fusion": _short(cfg.get("fusion", {}).get("_target_")),
                    "seed": cfg.get("seed", ""),
                    "epochs": cfg.get("trainer", {}).get("max_epochs", ""),
                    **{k: m.get(k) for k in COLUMNS},
                    "data_wait": wait.get("data_wait_share"),
                }
            )
    return rows


def markdown(rows: list[dict]) -> str:
    if not rows:
        return "(no runs with test_metrics.json)"
    keys = list(rows[0])
    fmt = lambda v: "" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v))  # noqa: E731
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(fmt(r[k]) for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("roots", nargs="*", default=["outputs/train"])
    args = ap.parse_args(argv)
    print(markdown(collect([Path(r) for r in args.roots])))


if __name__ == "__main__":
    main()
