#!/usr/bin/env python3
"""Checks the numbers of hand-written results tables against the CSVs they quote.

    python3 tools/check_doc_tables.py docs/results/*.md      (exit 1 on any mismatch)

A table is checked when the line before it (blank lines aside) is a marker comment, at the
start of a line, which a rendered page does not show:

    <!-- check-table csv=mixture-ratio/results.csv where=labels:1000,seed:0
         row=dataset:dial-turn-r{} col=algorithm:IQL=iql,PVO=pvo cell=final_success,best_success -->

* csv: the results CSV (`pbrl experiment`'s results.csv), relative to the Markdown file.
* where: fixed column values every quoted run must have.
* row: the CSV column the table's first column names; with `:TEMPLATE`, the first word of a
  row's first cell fills the template's `{}` (`0.25 (...)` → `dial-turn-r0.25`).
* col: the CSV column the other columns name, and each header's value (`HEADER=VALUE`; a
  header's spaces are left out here: `PT+IQL=pt-iql` for the header `PT + IQL`).
* cell: the CSV columns a cell shows, in order: `40 (52)` is final_success then best_success.
  Success and accuracy columns are fractions in the CSV and percentages in the table.

A cell that is one number per `cell` column (`40`, `40 (52)`) quotes the one run that matches;
`M ± S` quotes the mean and population standard deviation (ddof 0) of every matching run. A
quoted number agrees when it is the CSV's value rounded to the digits shown. Any other cell
(`–`, `queued`, prose) is not a quote and is skipped.
"""
import argparse
import csv
import math
import re
import sys
from pathlib import Path

MARKER = re.compile(r"^<!--\s*check-table\s+(.*?)\s*-->", re.S | re.M)  # at a line's start
NUM = r"[-+−]?\d+(?:\.\d+)?"
ONE = re.compile(rf"^({NUM})(?:\s*\(({NUM})\))?$")
MEAN_STD = re.compile(rf"^({NUM})\s*±\s*({NUM})$")
FRACTIONS = ("final_success", "best_success", "reward_heldout_accuracy")


def parse_marker(text):
    spec = {}
    for item in text.split():
        key, sep, value = item.partition("=")
        if not sep or key not in ("csv", "where", "row", "col", "cell"):
            raise ValueError(f"bad marker item {item!r} (expected csv=, where=, row=, col=, cell=)")
        spec[key] = value
    for key in ("csv", "row", "col", "cell"):
        if key not in spec:
            raise ValueError(f"marker lacks {key}=")
    where = dict(kv.split(":", 1) for kv in spec.get("where", "").split(",") if kv)
    row_field, _, row_template = spec["row"].partition(":")
    col_field, _, col_map = spec["col"].partition(":")
    headers = dict(kv.split("=", 1) for kv in col_map.split(",") if kv)
    return spec["csv"], where, row_field, row_template or "{}", col_field, headers, spec["cell"].split(",")


def table_after(lines, start):
    i = start
    while i < len(lines) and not lines[i].strip():
        i += 1
    rows = []
    while i < len(lines) and lines[i].lstrip().startswith("|"):
        rows.append([c.strip() for c in lines[i].strip().strip("|").split("|")])
        i += 1
    if len(rows) < 2:
        raise ValueError(f"line {start + 1}: no Markdown table after the marker")
    return rows[0], rows[2:], start + 1


def number(s):
    return float(s.replace("−", "-"))


def agrees(quoted, actual):
    digits = len(quoted.split(".")[1]) if "." in quoted else 0
    return abs(number(quoted) - actual) <= 0.5 * 10 ** -digits + 1e-9


def value(run, field):
    v = float(run[field])
    return 100 * v if field in FRACTIONS else v


def check_file(path):
    errors = []
    text = Path(path).read_text()
    lines = text.split("\n")
    checked = 0
    for m in MARKER.finditer(text):
        end_line = text[: m.end()].count("\n") + 1
        where_at = f"{path}:{end_line}"
        try:
            csv_rel, where, row_field, template, col_field, headers, cells = parse_marker(m.group(1))
            head, body, _ = table_after(lines, end_line)
            csv_path = Path(path).parent / csv_rel
            if not csv_path.exists():
                raise ValueError(f"{csv_path}: no such CSV")
            runs = [r for r in csv.DictReader(open(csv_path)) if all(r.get(k) == v for k, v in where.items())]
            head = [head[0]] + [h.replace(" ", "") for h in head[1:]]
            for h in head[1:]:
                if h not in headers:
                    raise ValueError(f"column {h!r} is not in the marker's col= map")
        except ValueError as e:
            errors.append(f"{where_at}: {e}")
            continue
        for row in body:
            key = template.replace("{}", row[0].split()[0]) if row[0] else ""
            for h, cell in zip(head[1:], row[1:]):
                match = [r for r in runs if r.get(row_field) == key and r.get(col_field) == headers[h]]
                at = f"{where_at}: row {row[0]!r}, column {h!r}"
                one, ms = ONE.match(cell), MEAN_STD.match(cell)
                if one:
                    quoted = [q for q in one.groups() if q is not None]
                    if len(quoted) != len(cells):
                        errors.append(f"{at}: {cell!r} has {len(quoted)} numbers, the marker names {len(cells)} columns")
                    elif len(match) != 1:
                        errors.append(f"{at}: {cell!r} quotes one run, {len(match)} in {csv_rel} match")
                    else:
                        for q, field in zip(quoted, cells):
                            if not agrees(q, value(match[0], field)):
                                errors.append(f"{at}: {q} quoted, {csv_rel} has {field} = {value(match[0], field):.4g}")
                    checked += 1
                elif ms:
                    if not match:
                        errors.append(f"{at}: {cell!r} quoted, no run in {csv_rel} matches")
                    else:
                        xs = [value(r, cells[0]) for r in match]
                        mean = sum(xs) / len(xs)
                        std = math.sqrt(sum((x - mean) ** 2 for x in xs) / len(xs))
                        if not (agrees(ms.group(1), mean) and agrees(ms.group(2), std)):
                            errors.append(f"{at}: {cell!r} quoted, {csv_rel} gives {mean:.4g} ± {std:.4g} over {len(xs)} runs")
                    checked += 1
    return checked, errors


def main():
    ap = argparse.ArgumentParser(description=__doc__.strip().split("\n")[0], epilog="The marker's syntax is in this script's header.")
    ap.add_argument("files", nargs="+", help="Markdown files (e.g. docs/results/*.md)")
    paths = ap.parse_args().files
    total, failed = 0, []
    for p in paths:
        try:
            checked, errors = check_file(p)
        except OSError as e:
            failed.append(f"{p}: {e.strerror}")
            continue
        total += checked
        failed += errors
    for e in failed:
        print(f"error: {e}", file=sys.stderr)
    print(f"{total} quoted cells checked in {len(paths)} files, {len(failed)} disagree")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
