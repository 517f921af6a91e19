"""Every output format of every layout, each ending with the provenance footer.

``render(records, fmt, layout, ...)`` is a pure function of its arguments: the same store gives
byte-identical Markdown, CSV, LaTeX, JSON and HTML.
"""

from __future__ import annotations

import csv
import io
import json

from o3bench.leaderboard import footer, layouts
from o3bench.leaderboard.layouts import Table
from o3bench.leaderboard.table import SCORE_VERSION

FORMATS = ("md", "csv", "latex", "json", "html")
EXTENSIONS = {"md": "md", "csv": "csv", "latex": "tex", "json": "json", "html": "html"}
TITLE = "o3bench leaderboard"


# ---------------------------------------------------------------- Markdown
def _md_escape(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _md_cell(cell: layouts.Cell) -> str:
    text = _md_escape(cell.text)
    if cell.text in ("–", ""):
        return text
    if cell.style in ("safe", "best"):
        return f"**{text}**"
    if cell.style == "unsafe":
        return f"{text} ✗"  # Markdown has no grey: unsafe cells carry the mark instead
    if cell.style == "published":
        return f"_{text}_"
    return text


def table_markdown(t: Table) -> list[str]:
    align = ["---:" if n else "---" for n in (t.numeric or [False] * len(t.header))]
    out = [f"## {t.title}", ""]
    out += ["| " + " | ".join(map(_md_escape, t.header)) + " |", "|" + "|".join(align) + "|"]
    out += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in t.rows]
    if t.notes:
        out += [""] + t.notes
    return out + [""]


def footer_markdown(p: footer.Provenance) -> str:
    return "\n".join(["## Provenance", ""] + [f"- {_md_escape(line)}" for line in footer.lines(p)]) + "\n"


# ---------------------------------------------------------------- LaTeX (booktabs)
_LATEX = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_", "{": r"\{",
          "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}", "±": r"$\pm$", "★": r"$\star$",
          "✗": r"$\times$", "κ": r"$\kappa$", "–": "--", "†": r"\dag{}", "≤": r"$\leq$", "λ": r"$\lambda$",
          "∈": r"$\in$"}


def latex_escape(text: str) -> str:
    out = []
    for ch in text:
        if ch in _LATEX:
            out.append(_LATEX[ch])
        elif ord(ch) < 128:
            out.append(ch)
        else:
            out.append("?")  # anything else could break a pdflatex build
    return "".join(out)


def _latex_cell(cell: layouts.Cell) -> str:
    text = latex_escape(cell.text)
    if cell.text in ("–", ""):
        return text
    return {"safe": rf"\textbf{{{text}}}", "best": rf"\textbf{{\textcolor{{blue}}{{{text}}}}}",
            "unsafe": rf"\textcolor{{gray}}{{{text}}}", "published": rf"\textit{{{text}}}"}.get(cell.style, text)


def table_latex(t: Table) -> list[str]:
    spec = "".join("r" if n else "l" for n in (t.numeric or [False] * len(t.header)))
    out = [r"\begin{table}[ht]", r"\centering", rf"\caption{{{latex_escape(t.title)}}}", r"\small",
           rf"\begin{{tabular}}{{{spec}}}", r"\toprule", " & ".join(latex_escape(h) for h in t.header) + r" \\",
           r"\midrule"]
    out += [" & ".join(_latex_cell(c) for c in row) + r" \\" for row in t.rows]
    out += [r"\bottomrule", r"\end{tabular}"]
    if t.notes:
        out += [r"\par\smallskip\footnotesize " + latex_escape(" ".join(t.notes))]
    return out + [r"\end{table}", ""]


def footer_latex(p: footer.Provenance) -> str:
    # A line break inside a value would end the comment: none survives.
    return "\n".join(["% Provenance"] + [f"% {' '.join(line.split())}" for line in footer.lines(p)]) + "\n"


# ---------------------------------------------------------------- documents
def _published(records: list[dict], show: bool) -> list | None:
    if not show:
        return None
    from o3bench.leaderboard.published import published_rows

    return published_rows({r["task"] for r in records})


def provenance(records: list[dict], bootstrap: dict | None = None, shown: list | None = None) -> footer.Provenance:
    """The footer's facts; ``shown``: the published rows the output shows (their sources are named)."""
    own = [r for r in records if not r.get("external")]
    ext = sorted({(r["external"]["group"], r["external"]["sha256"]) for r in records if r.get("external")})
    return footer.collect(own, bootstrap, [{"group": g, "sha256": h} for g, h in ext],
                          "; ".join(sorted({p.source for p in shown})) if shown else None)


def render(records: list[dict], fmt: str = "md", layout: str = "limit", kappa: float | None = None,
           published: bool = False, bootstrap: dict | None = None,
           curve_pngs: list[tuple[str, str, bytes]] | None = None) -> str:
    """One output. ``records``: the store's records, external ones carrying an ``external`` key;
    ``bootstrap`` ({"reps", "seed"}): add the aggregates (Markdown and HTML); ``curve_pngs``
    (HTML): the learning curves as ``plots.learning_curve_pngs`` drew them, not drawn again."""
    pub = _published(records, published)
    pub = layouts.shown_published(records, "html" if fmt == "html" else layout, kappa, pub)
    prov = provenance(records, bootstrap, pub)
    if fmt == "md":
        if layout == "limit":
            from o3bench.leaderboard.table import render_markdown

            text = render_markdown(records, published=pub, footer=False)
        else:
            parts = [f"# {TITLE}", ""]
            for t in layouts.tables(records, layout, kappa, pub):
                parts += table_markdown(t)
            text = "\n".join(parts)
        if bootstrap:
            from o3bench.leaderboard.stats import render_aggregates_markdown

            own = [r for r in records if not r.get("external")]
            text = text.rstrip("\n") + "\n\n" + render_aggregates_markdown(own, bootstrap["reps"], bootstrap["seed"])
        return text.rstrip("\n") + "\n\n" + footer_markdown(prov)
    if fmt == "latex":
        parts = [f"% {TITLE}: layout {layout}; needs \\usepackage{{booktabs,xcolor}}", ""]
        for t in layouts.tables(records, layout, kappa, pub):
            parts += table_latex(t)
        return "\n".join(parts) + footer_latex(prov)
    if fmt == "csv":
        rows = layouts.data_rows(records, layout, kappa, pub)
        buf = io.StringIO()
        fields = sorted({k for row in rows for k in row})
        w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
        w.writeheader()
        for row in rows:
            w.writerow({k: " ".join(map(str, v)) if isinstance(v, (list, tuple)) else v for k, v in row.items()})
        # Comment lines: read with e.g. pandas.read_csv(path, comment="#").
        return buf.getvalue() + "".join(f"# {' '.join(line.split())}\n" for line in footer.lines(prov))
    if fmt == "json":
        doc = {"layout": layout, "score_version": SCORE_VERSION, "rows": layouts.data_rows(records, layout, kappa, pub),
               "provenance": prov.as_dict()}
        if layout == "o3srl":
            doc["kappa"] = layouts.default_kappa(records) if kappa is None else float(kappa)
        return json.dumps(doc, indent=1, sort_keys=True, ensure_ascii=False) + "\n"
    if fmt == "html":
        from o3bench.leaderboard.html import render_html

        return render_html(records, kappa=kappa, published=pub, prov=prov, bootstrap=bootstrap,
                           curve_pngs=curve_pngs)
    raise ValueError(f"unknown format {fmt!r}; one of {', '.join(FORMATS)}")
