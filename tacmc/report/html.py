"""The report as one self-contained HTML page: CSS inline, figures embedded as base64 PNG, no
script and nothing fetched, so the file can be mailed, archived or opened offline.

Pure rendering: it gets DataFrames, strings and PNG bytes from :mod:`tacmc.report.analysis`
and returns HTML text. Numbers are shown with 3 significant digits (:func:`fmt_sig`).
"""

from __future__ import annotations

import base64
import html
import math
import re
from collections.abc import Iterable, Sequence

import numpy as np
import pandas as pd

SYMBOLS = {"mu": "μ", "theta": "θ", "phi": "φ", "dv": "δv", "theta_dot": "dθ/dt"}
VERDICT_CLASSES = ("honest", "overconfident", "conservative", "undetermined")

CSS = """
:root { --fg: #1d2430; --muted: #5b6573; --line: #d5dae1; --head: #eef1f5; }
* { box-sizing: border-box; }
body { font: 14px/1.45 system-ui, -apple-system, "Segoe UI", "DejaVu Sans", sans-serif;
       color: var(--fg); margin: 1.5rem 2rem 3rem; max-width: 1500px; }
h1 { font-size: 1.55rem; margin: 0 0 .3rem; }
h2 { font-size: 1.2rem; margin: 2rem 0 .5rem; border-bottom: 1px solid var(--line);
     padding-bottom: .2rem; }
h3 { font-size: 1.02rem; margin: 1.4rem 0 .4rem; }
p, li { max-width: 62rem; }
.meta { color: var(--muted); margin: 0 0 1rem; }
code { font: 0.92em ui-monospace, "DejaVu Sans Mono", monospace; }
.scroll { overflow-x: auto; }
table { border-collapse: collapse; font-variant-numeric: tabular-nums; margin: .3rem 0 .6rem; }
th, td { border: 1px solid var(--line); padding: .25rem .5rem; vertical-align: top; }
thead th { background: var(--head); font-weight: 600; text-align: center; }
td.num, th.num { text-align: right; white-space: nowrap; }
td.key { white-space: nowrap; font-weight: 600; }
table.long { font-size: 12.5px; }
table.long td { padding: .15rem .45rem; white-space: nowrap; }
table.long tbody tr:nth-child(even) { background: #f8f9fb; }
table.comparison tbody tr { border-top: 2px solid var(--line); }
table.comparison td.axis { text-align: right; white-space: nowrap; }
.rms { display: block; font-weight: 600; }
.sig { display: block; color: var(--muted); font-size: 12px; }
td.r-hi { background: #fde5e2; }
td.r-lo { background: #fff3d6; }
.badge { display: inline-block; padding: .05rem .5rem; border-radius: .7rem; font-weight: 600;
         font-size: 12.5px; white-space: nowrap; }
.v-honest { background: #d9f2df; color: #12592a; }
.v-overconfident { background: #fbd5d0; color: #8a1c10; }
.v-conservative { background: #fdebc2; color: #7a4b00; }
.v-undetermined { background: #e4e7ec; color: #414b59; }
.why { color: var(--muted); font-size: 11.5px; line-height: 1.3; margin-top: .15rem;
       white-space: normal; min-width: 14em; max-width: 19em; }
td.num .why { min-width: 0; text-align: right; }
.rule { background: #f6f7f9; border-left: 3px solid #9aa5b4; padding: .5rem .8rem;
        max-width: 62rem; font-size: 13px; }
.legend-swatches span { margin-right: 1rem; }
figure { margin: .8rem 0 1.4rem; }
figure img { max-width: 100%; height: auto; border: 1px solid var(--line); }
figcaption { color: var(--muted); font-size: 13px; max-width: 62rem; margin-top: .2rem; }
details { margin: .8rem 0; }
summary { cursor: pointer; font-weight: 600; }
"""


def esc(s) -> str:
    return html.escape(str(s), quote=True)


def fmt_value(v, fmt_float) -> str:
    """A table cell's text: None and NaN/NA as ``""``, booleans as ``true``/``false``,
    integers as they are, other floats through ``fmt_float(float)``, anything else ``str``."""
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return "" if math.isnan(v) else fmt_float(float(v))
    try:
        if pd.isna(v):
            return ""
    except (TypeError, ValueError):
        pass
    return str(v)


def fmt_sig(v, digits: int = 3) -> str:
    """``v`` with ``digits`` significant digits: ``8.9 -> "8.90"``, ``1234 -> "1230"``,
    ``0.012345 -> "0.0123"``; scientific outside [1e-3, 1e6); NaN/None as ``""``; ints and
    strings unchanged."""
    return fmt_value(v, lambda x: _sig(x, digits))


def _sig(x: float, digits: int) -> str:
    if math.isinf(x):
        return "inf" if x > 0 else "−inf"
    if x == 0:
        return "0"
    x = float(f"{x:.{digits}g}")  # round first: 9.996 -> 10.0, then count digits of that
    e = math.floor(math.log10(abs(x)))
    if -3 <= e < 6:
        return f"{x:.{max(0, digits - 1 - e)}f}"
    return f"{x:.{digits - 1}e}"


def fmt_seconds(v, never: str = "never") -> str:
    """A time in s with 3 significant digits; ``never`` for inf/NaN."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        return esc(v)
    return never if not math.isfinite(x) else fmt_sig(x)


_Q = re.compile(r"\b(theta_dot|theta|mu|phi|dv)_([xyz])\b")


def pretty_quantity(text: str) -> str:
    """HTML: ``mu_x`` -> ``μ<sub>x</sub>`` inside already escaped text."""
    return _Q.sub(lambda m: f"{SYMBOLS[m.group(1)]}<sub>{m.group(2)}</sub>", text)


def table(
    df: pd.DataFrame,
    cls: str = "long",
    times: Iterable[str] = (),
    never: str = "never",
) -> str:
    """``df`` as an HTML table (no index): numbers right-aligned with 3 significant digits,
    NaN empty; in the columns named in ``times`` inf/NaN read ``never``."""
    times = set(times)
    numeric = {
        c: pd.api.types.is_numeric_dtype(df[c]) and not pd.api.types.is_bool_dtype(df[c])
        for c in df.columns
    }
    head = "".join(f"<th>{esc(c)}</th>" for c in df.columns)
    body = []
    for row in df.itertuples(index=False, name=None):
        tds = []
        for c, v in zip(df.columns, row, strict=True):
            text = fmt_seconds(v, never) if c in times else esc(fmt_sig(v))
            tds.append(f'<td class="num">{text}</td>' if numeric[c] or c in times
                       else f"<td>{text}</td>")
        body.append("<tr>" + "".join(tds) + "</tr>")
    return (f'<div class="scroll"><table class="{esc(cls)}"><thead><tr>{head}</tr></thead>'
            f"<tbody>{''.join(body)}</tbody></table></div>")


def comparison(
    summary: pd.DataFrame,
    by: Sequence[str],
    quantities: Sequence[str],
    unit: str,
    band: tuple = (0.8, 1.25),
) -> str:
    """The wide comparison table, one ``<tr class="cell">`` per row of ``summary`` (see
    :func:`tacmc.report.analysis.cell_summary`): the cell's keys, the final RMS over σ of each
    μ, θ, φ axis (tinted when RMS/σ leaves ``band``; where the cell is the paper's, the
    paper's one-run figure under it), verdict, diverged, settling, wall time."""
    keys = list(by) + (["run"] if "run" in summary.columns else [])
    groups: dict = {}
    for q in quantities:
        g, _, a = q.rpartition("_")
        groups.setdefault(g, []).append(a)
    h1 = [f'<th rowspan="2" scope="col">{esc(k)}</th>' for k in keys]
    h1 += [f'<th colspan="{len(ax)}" scope="colgroup">{SYMBOLS.get(g, esc(g))} final RMS'
           f'<br><span class="sig">over the filter σ [{esc(unit)}]</span></th>'
           for g, ax in groups.items()]
    h1 += ['<th rowspan="2" scope="col">verdict</th>',
           '<th rowspan="2" scope="col">diverged<br><span class="sig">of n</span></th>',
           '<th rowspan="2" scope="col">settling [s]</th>',
           '<th rowspan="2" scope="col">wall time [s]</th>']
    h2 = [f'<th scope="col">{esc(a)}</th>' for ax in groups.values() for a in ax]
    lo, hi = band
    body = []
    for _, r in summary.iterrows():
        tds = [f'<td class="key">{esc(fmt_sig(r[k]))}</td>' for k in keys]
        for q in quantities:
            rms, sig = r.get(f"{q}_rms", math.nan), r.get(f"{q}_sigma", math.nan)
            ratio = rms / sig if sig and np.isfinite(sig) and sig > 0 else math.nan
            cls = "axis"
            if np.isfinite(ratio) and ratio > hi:
                cls += " r-hi"
            elif np.isfinite(ratio) and ratio < lo:
                cls += " r-lo"
            title = f' title="{esc(q)}: RMS/σ = {ratio:.2f}"' if np.isfinite(ratio) else ""
            if not np.isfinite(rms) and not np.isfinite(sig):
                tds.append(f'<td class="{cls}">–</td>')
                continue
            pub = r.get(f"{q}_paper", math.nan)
            pub = (f'<span class="sig paper">paper {fmt_sig(pub)}</span>'
                   if pub is not None and np.isfinite(pub) else "")
            tds.append(f'<td class="{cls}"{title}><span class="rms">{fmt_sig(rms)}</span>'
                       f'<span class="sig">σ {fmt_sig(sig)}</span>{pub}</td>')
        v = str(r["verdict"])
        vcls = v if v in VERDICT_CLASSES else "undetermined"
        tds.append(f'<td class="verdict"><span class="badge v-{vcls}">{esc(v)}</span>'
                   f'<div class="why">{pretty_quantity(esc(r["reason"]))}</div></td>')
        tds.append(f'<td class="num">{int(r["diverged"])} / {int(r["n"])}</td>')
        sq = r.get("settling_quantity", "")
        sq = f'<div class="why">{pretty_quantity(esc(sq))}</div>' if sq else ""
        tds.append(f'<td class="num">{fmt_seconds(r["settling_s"])}{sq}</td>')
        tds.append(f'<td class="num">{fmt_sig(r["wall_time_s"])}</td>')
        body.append(f'<tr class="cell" data-verdict="{esc(v)}">' + "".join(tds) + "</tr>")
    return ('<div class="scroll"><table id="comparison" class="comparison"><thead>'
            f"<tr>{''.join(h1)}</tr><tr>{''.join(h2)}</tr></thead>"
            f"<tbody>{''.join(body)}</tbody></table></div>")


def figure(png: bytes, alt: str, caption: str = "") -> str:
    """A PNG embedded as a ``data:`` URI, with its caption (HTML)."""
    data = base64.b64encode(png).decode("ascii")
    cap = f"<figcaption>{caption}</figcaption>" if caption else ""
    return f'<figure><img src="data:image/png;base64,{data}" alt="{esc(alt)}">{cap}</figure>'


def document(title: str, body: Iterable[str]) -> str:
    """The whole page: ``<!doctype html>`` with the CSS inline and ``body`` in order."""
    return (
        '<!doctype html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f"<title>{esc(title)}</title>\n<style>{CSS}</style>\n</head>\n<body>\n"
        + "\n".join(body)
        + "\n</body>\n</html>\n"
    )
