"""Does a written report tell one story? Checks of ``report.html`` and its figures against
``diagnosis.json`` (the statements the page makes) and against what the figures recorded when they were
drawn (figures.save_figure: layout problems, axis labels). ``check_report(DIR)`` returns the problems in
words, an empty list when there is none; the tests run it on the demo's, a synthetic and the real V1_01's
reports."""
from __future__ import annotations

import html as html_lib
import json
import re
from pathlib import Path

from .. import timebase
from .effect_tests import COMPARABLE_FRACTION, OBSERVABLE_RATIO
from .figures import recorded_axes, recorded_layout


def _rows(page: str) -> dict[str, str]:
    """The effect table's rows of ``page`` as text, by effect name (the second cell)."""
    out = {}
    table = page.split("<h2>Effect tests", 1)[-1].split("</table>", 1)[0]
    for row in re.findall(r"<tr class='[^']*'>(.*?)</tr>", table, flags=re.S):
        cells = [html_lib.unescape(re.sub(r"<[^>]+>", "", c)).replace("\xa0", " ").strip()
                 for c in re.findall(r"<td[^>]*>(.*?)</td>", row, flags=re.S)]
        if len(cells) >= 3:
            out[cells[1].lstrip("↳ ").strip()] = " | ".join(cells)
    return out


def check_report(out_dir) -> list[str]:
    """Every disagreement between the report's page, its figures and diagnosis.json (module docstring)."""
    out_dir = Path(out_dir)
    js = json.loads((out_dir / "diagnosis.json").read_text())
    page = (out_dir / "report.html").read_text(encoding="utf-8")
    text = html_lib.unescape(page)
    problems = []
    for what in ("headline", "verdict"):
        if js[what] not in text:
            problems.append(f"the page does not state diagnosis.json's {what}: {js[what]!r}")
    origin = (js.get("dataset", {}).get("time_origin") or {}).get("what", "the first image")
    want = timebase.label(origin)
    for name, f in (js.get("figures") or {}).items():
        path = out_dir / f
        if not path.is_file():
            problems.append(f"{f}: listed in diagnosis.json, not written")
            continue
        if f not in page:
            problems.append(f"{f}: not on the page")
        layout = recorded_layout(path)
        if layout != "ok":
            problems.append(f"{f}: {layout or 'not drawn by figures.save_figure (layout unchecked)'}")
        for x, y in recorded_axes(path):
            for label in (x, y):
                if label.startswith("time") and label != want:
                    problems.append(f"{f}: time axis {label!r}, the report's axis is {want!r}")
                if label and "[" not in label and "(σ)" not in label and label not in ("d²",) and not label.startswith("#"):
                    if not re.search(r"\[.*\]|χ²|fraction|−log10|σ\b|gain", label):
                        problems.append(f"{f}: axis label {label!r} has no unit")
    rows = _rows(page)
    for e in js.get("effects", []):
        row = rows.get(e["name"])
        if row is None:
            problems.append(f"{e['name']}: no row in the effect table")
            continue
        if e.get("status") and e["status"] not in row:
            problems.append(f"{e['name']}: the table says {row!r}, diagnosis.json's status is {e['status']!r}")
        lr = e.get("likelihood_ratio") or {}
        few = lr.get("common_fraction") is not None and lr["common_fraction"] < COMPARABLE_FRACTION
        if few != bool(lr.get("withheld")) or (few and "withheld" not in row):
            problems.append(f"{e['name']}: LR over {lr.get('common_fraction')} of the innovations matched, "
                            f"withheld: {lr.get('withheld')!r}, row {row!r}")
        informed = all(r < OBSERVABLE_RATIO for r in e.get("sigma_ratio", []))
        if informed != bool(e["observable"]):
            problems.append(f"{e['name']}: observable {e['observable']} but σ_post/σ_prior {e['sigma_ratio']}")
        if "not informed" in (e.get("status") or "") and informed:
            problems.append(f"{e['name']}: 'not informed' next to σ_post/σ_prior {e['sigma_ratio']} "
                            f"(all < {OBSERVABLE_RATIO})")
    caption = (js.get("captions") or {}).get("estimate", "")
    if not (js.get("dataset", {}).get("simulated") or {}).get("hidden_effects") and (
            "on the truth" in caption or "truth dashed" in caption):
        problems.append("estimate.png's caption speaks of the effect's truth; the data set has none (no truth.json)")
    return problems
