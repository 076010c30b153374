"""The campaign's HTML report: one static, self-contained file (inline CSS and SVG, no script, nothing fetched):
totals, the pass/fail matrix (missions x sizes x scenarios x faults down, wind x seed across), pass rate against
wind and against seed, a closest-approach histogram, and the failing rows with their logs and rerun commands."""

from __future__ import annotations

import html
from collections import defaultdict
from pathlib import Path
from typing import Any, cast

from .spec import Campaign
from .store import Store

PASS, FAIL, LOST, PENDING = "#2e9d4b", "#d0342c", "#8a8a8a", "#e8e8e8"
BADGE_PASS, BADGE_FAIL = "#1f7a38", "#a8261f"     # the totals' colours (not the matrix's: a test counts its cells)
CSS = """body{font-family:sans-serif;margin:24px;color:#222}h1{font-size:22px}h2{font-size:17px;margin-top:28px}
table{border-collapse:collapse;font-size:12px}td,th{border:1px solid #bbb;padding:3px 6px;text-align:left}
td.c{width:46px;height:26px;text-align:center;color:#fff;font-weight:bold}th.r{font-weight:normal}
.tot span{display:inline-block;padding:6px 12px;margin-right:8px;color:#fff;font-weight:bold}
code{font-size:11px}"""


def _esc(v: Any) -> str:
    return html.escape("" if v is None else str(v))


def _color(r: dict[str, Any]) -> str:
    if r["outcome"] == "PENDING":
        return PENDING
    if r["outcome"] == "LOST":
        return LOST
    return PASS if r["passed"] else FAIL


def _short(outcome: str) -> str:
    return {"SUCCESS": "OK", "DEGRADED": "DEG", "FAILED": "FAIL", "CRASH": "CRSH", "TIMEOUT": "TIME",
            "ERROR": "ERR", "LOST": "LOST", "PENDING": "..."}.get(outcome, outcome[:4])


def _matrix(rows: list[dict[str, Any]]) -> str:
    cols = sorted({(r["wind"], r["seed"]) for r in rows})
    lines: dict[tuple, dict[tuple, dict[str, Any]]] = defaultdict(dict)
    for r in rows:
        lines[(r["mission"], r["vehicles"], r["scenario"], r["fault"])][(r["wind"], r["seed"])] = r
    head = "".join(f"<th>wind {w:g}<br>seed {s}</th>" for w, s in cols)
    out = [f'<table class="matrix"><tr><th>mission</th><th>vehicles</th><th>scenario</th><th>fault</th>'
           f'<th>expect</th>{head}</tr>']
    for key, cells in lines.items():
        any_row = next(iter(cells.values()))
        tds = []
        for c in cols:
            cell = cells.get(c)
            if cell is None:
                tds.append("<td></td>")
                continue
            title = _esc(f"{cell['id']}: {cell['outcome']} ({cell.get('why') or ''})")
            label = _short(cell["outcome"])
            if cell.get("log"):
                label = f'<a href="{_esc(cell["log"])}" style="color:#fff">{label}</a>'
            tds.append(f'<td class="c" style="background:{_color(cell)}" title="{title}">{label}</td>')
        out.append(f'<tr><th class="r">{_esc(key[0])}</th><th class="r">{key[1]}</th><th class="r">{_esc(key[2])}'
                   f'</th><th class="r">{_esc(key[3])}</th><th class="r">{_esc(any_row["expect"])}</th>'
                   f'{"".join(tds)}</tr>')
    out.append("</table>")
    return "\n".join(out)


def _bars(title: str, groups: list[tuple[str, int, int, int]], xlabel: str) -> str:
    """Stacked bars (passed, failed, lost) per group: an inline SVG."""
    w, h, left, bottom = max(260, 60 * len(groups) + 80), 220, 46, 40
    top = max([p + f + lo for _, p, f, lo in groups] + [1])
    bw = (w - left - 20) / max(1, len(groups))
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" role="img" aria-label="{_esc(title)}">',
             f'<text x="{w / 2}" y="14" text-anchor="middle" font-size="13">{_esc(title)}</text>',
             f'<line x1="{left}" y1="{h - bottom}" x2="{w - 10}" y2="{h - bottom}" stroke="#444"/>',
             f'<line x1="{left}" y1="24" x2="{left}" y2="{h - bottom}" stroke="#444"/>',
             f'<text x="{left - 6}" y="28" text-anchor="end" font-size="10">{top}</text>',
             f'<text x="{left - 6}" y="{h - bottom}" text-anchor="end" font-size="10">0</text>',
             f'<text x="{w / 2}" y="{h - 6}" text-anchor="middle" font-size="11">{_esc(xlabel)}</text>']
    scale = (h - bottom - 28) / top
    for i, (label, p, f, lo) in enumerate(groups):
        x = left + i * bw + bw * 0.15
        y: float = h - bottom
        for n, color in ((p, PASS), (f, FAIL), (lo, LOST)):
            if n:
                parts.append(f'<rect x="{x:.1f}" y="{y - n * scale:.1f}" width="{bw * 0.7:.1f}" '
                             f'height="{n * scale:.1f}" fill="{color}"><title>{n}</title></rect>')
                y -= n * scale
        parts.append(f'<text x="{x + bw * 0.35:.1f}" y="{h - bottom + 14}" text-anchor="middle" '
                     f'font-size="10">{_esc(label)}</text>')
    parts.append("</svg>")
    return "".join(parts)


def _by(rows: list[dict[str, Any]], key: str) -> list[tuple[str, int, int, int]]:
    acc: dict[Any, list[int]] = defaultdict(lambda: [0, 0, 0])
    for r in rows:
        if r["outcome"] == "PENDING":
            continue
        acc[r[key]][0 if r["passed"] else 2 if r["outcome"] == "LOST" else 1] += 1
    return cast(list[tuple[str, int, int, int]],   # (each v is a list of 3 counts)
                [(f"{k:g}" if isinstance(k, float) else str(k), *v) for k, v in sorted(acc.items())])


def _histogram(rows: list[dict[str, Any]], bins: int = 12) -> str:
    vals = [(float(r["closest_m"]), bool(r["passed"])) for r in rows if r.get("closest_m") not in (None, "")]
    if not vals:
        return "<p>No closest approach recorded (single-vehicle runs, or nothing ran yet).</p>"
    lo, hi = 0.0, max(v for v, _ in vals) * 1.05 or 1.0
    step = (hi - lo) / bins
    counts = [[0, 0] for _ in range(bins)]
    for v, ok in vals:
        counts[min(bins - 1, int((v - lo) / step))][0 if ok else 1] += 1
    groups = [(f"{lo + i * step:.2f}", p, f, 0) for i, (p, f) in enumerate(counts)]
    return _bars(f"closest approach between vehicles (m), {len(vals)} runs", groups, "bin start (m)")


def write_report(camp: Campaign, store: Store, out_dir: Path) -> Path:
    rows = store.table(camp)
    n_pass = sum(1 for r in rows if r["passed"])
    n_lost = sum(1 for r in rows if r["outcome"] == "LOST")
    n_pend = sum(1 for r in rows if r["outcome"] == "PENDING")
    n_fail = len(rows) - n_pass - n_lost - n_pend
    failing = [r for r in rows if r["outcome"] != "PENDING" and not r["passed"]]
    fail_rows = "".join(
        f"<tr><td><code>{_esc(r['id'])}</code></td><td>{_esc(r['mission'])} n={r['vehicles']} {_esc(r['scenario'])} "
        f"seed={r['seed']} wind={r['wind']:g} {_esc(r['fault'])}</td><td>{_esc(r['expect'])}</td>"
        f"<td>{_esc(r['outcome'])}</td><td>{_esc(r.get('why'))}</td><td>"
        + (f'<a href="{_esc(r["log"])}">{_esc(r["log"])}</a>' if r.get("log") else "-")
        + f"</td><td><code>{_esc(r.get('rerun'))}</code></td></tr>" for r in failing)
    pending = f'<span style="background:#999">pending {n_pend}</span>' if n_pend else ""
    body = f"""<!DOCTYPE html><html><head><meta charset="utf-8"><title>campaign {_esc(camp.name)}</title>
<style>{CSS}</style></head><body>
<h1>Campaign {_esc(camp.name)}</h1>
<p>{_esc(camp.path)}: {len(rows)} rows ({len(camp.missions)} missions x sizes x scenarios x {len(camp.seeds)} seeds x
{len(camp.wind)} wind x {len(camp.faults)} faults), speedup {camp.speedup:g}, timeout {camp.timeout_s:g} sim s.</p>
<p class="tot"><span style="background:{BADGE_PASS}">passed {n_pass}</span>
<span style="background:{BADGE_FAIL}">failed {n_fail}</span><span style="background:{LOST}">lost {n_lost}</span>
{pending}</p>
<h2>Pass/fail matrix</h2>
<p>Green: met its expectation; red: missed it (the cell links to its flight log); grey: lost. OK SUCCESS, DEG
DEGRADED, FAIL FAILED, CRSH CRASH, TIME TIMEOUT, ERR ERROR.</p>
{_matrix(rows)}
<h2>Outcome against wind and seed</h2>
{_bars("runs by wind (m/s)", _by(rows, "wind"), "wind (m/s)")}
{_bars("runs by seed", _by(rows, "seed"), "seed")}
<h2>Closest approach</h2>
{_histogram(rows)}
<h2>Rows that missed their expectation ({len(failing)})</h2>
<table><tr><th>id</th><th>row</th><th>expected</th><th>outcome</th><th>why</th><th>log</th><th>rerun</th></tr>
{fail_rows}</table>
<p>Every row: <a href="results.csv">results.csv</a>, <a href="results.json">results.json</a>.</p>
</body></html>
"""
    path = out_dir / "report.html"
    out_dir.mkdir(parents=True, exist_ok=True)
    path.write_text(body)
    return path
