"""A campaign's summary: totals per error type and the markdown tables of summary.md (per
block, per block and first fault alternative, totals)."""

from __future__ import annotations

from collections import Counter
from typing import Any

from scenarios.consequence import ERROR_TYPES


def totals(records: list[dict[str, Any]]) -> dict[str, int]:
    """Runs, runs with errors, and runs per error type."""
    c = Counter(t for r in records for t in r["error_types"])
    return {
        "runs": len(records),
        "errors": sum(bool(r["error_types"]) for r in records),
        **{t: c.get(t, 0) for t in ERROR_TYPES},
    }


def _pct(n: int, d: int) -> str:
    return f"{n} ({100.0 * n / d:.0f}%)" if d else "0"


def _rows(records: list[dict[str, Any]], key) -> dict[Any, list[dict[str, Any]]]:
    groups: dict[Any, list[dict[str, Any]]] = {}
    for r in records:
        groups.setdefault(key(r), []).append(r)
    return groups


def summary_markdown(result: dict[str, Any]) -> str:
    """Markdown tables: per block (the published table's shape), per block and first fault
    alternative (only where a block has several: else it repeats the first), and totals."""
    blocks = result["blocks"]
    cols = list(dict.fromkeys(k for b in blocks for k in b["columns"]))
    kinds = [t for t in ERROR_TYPES if result["totals"][t]] or ["block-drop", "dropoff failure"]
    head = ["block", *cols, "runs", "errors", *kinds]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    by_block = _rows(result["runs"], lambda r: r["block"])
    for b in blocks:
        rs = by_block.get(b["name"], [])
        tot = totals(rs)
        cells = [
            b["name"],
            *(b["columns"].get(k, "") for k in cols),
            str(len(rs)),
            _pct(tot["errors"], len(rs)),
            *(_pct(tot[k], len(rs)) for k in kinds),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    by_first = _rows(result["runs"], lambda r: (r["block"], r["scenario"].split("+")[0]))
    if len(by_first) > len(by_block):  # else it would repeat the first table row for row
        lines += [
            "",
            "| block | first fault | runs | errors | " + " | ".join(kinds) + " |",
            "|" + "---|" * (4 + len(kinds)),
        ]
        for (blk, first), rs in by_first.items():
            tot = totals(rs)
            cells = [
                blk,
                first,
                str(len(rs)),
                _pct(tot["errors"], len(rs)),
                *(_pct(tot[k], len(rs)) for k in kinds),
            ]
            lines.append("| " + " | ".join(cells) + " |")
    t = result["totals"]
    lines += [
        "",
        f"Total: {t['runs']} runs over {len(result['demos'])} demonstrations, "
        f"{t['errors']} with errors: " + ", ".join(f"{t[k]} {k}" for k in ERROR_TYPES),
    ]
    return "\n".join(lines) + "\n"
