"""One self-contained static HTML page: every layout's tables (sortable by a click on a column
header, a few lines of inline script), the plots as inline base64 PNGs, and the provenance. It
loads nothing from the network: no external script, style sheet, font or image.
"""

from __future__ import annotations

import base64
import html
import tempfile
from pathlib import Path

from o3bench.leaderboard import footer, layouts
from o3bench.leaderboard.layouts import Table

# Why inline and tiny: the page must open from a file with no network. Click a header: rows
# sorted by that column's data-sort (numbers as numbers, "" last), again to reverse.
SORT_SCRIPT = """
document.querySelectorAll("table.sortable").forEach(function (table) {
  table.querySelectorAll("th").forEach(function (th, col) {
    th.addEventListener("click", function () {
      var ascending = th.getAttribute("aria-sort") !== "ascending";
      table.querySelectorAll("th").forEach(function (h) { h.removeAttribute("aria-sort"); });
      th.setAttribute("aria-sort", ascending ? "ascending" : "descending");
      var body = table.tBodies[0];
      var rows = Array.prototype.slice.call(body.rows);
      function key(row) {
        var v = row.cells[col].getAttribute("data-sort");
        if (v === null || v === "") { return null; }
        var n = Number(v);
        return isNaN(n) ? v : n;
      }
      rows.sort(function (a, b) {
        var x = key(a), y = key(b);
        if (x === null && y === null) { return 0; }
        if (x === null) { return 1; }
        if (y === null) { return -1; }
        var c = (typeof x === "number" && typeof y === "number") ? x - y : String(x).localeCompare(String(y));
        return ascending ? c : -c;
      });
      rows.forEach(function (row) { body.appendChild(row); });
    });
  });
});
"""

STYLE = """
body { font-family: sans-serif; margin: 2em; max-width: 80em; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; }
th, td { padding: 0.2em 0.6em; border-bottom: 1px solid #ddd; text-align: right; white-space: nowrap; }
th:first-child, td:first-child { text-align: left; }
th { cursor: pointer; border-bottom: 2px solid #333; user-select: none; }
th[aria-sort="ascending"]::after { content: " \\25B2"; }
th[aria-sort="descending"]::after { content: " \\25BC"; }
td.safe { font-weight: bold; }
td.best { font-weight: bold; background: #d8ebff; }
td.unsafe { color: #888; }
td.published { font-style: italic; color: #555; }
p.note { font-size: 0.9em; color: #444; }
img.plot { max-width: 100%; display: block; margin: 0.5em 0 1.5em; }
footer { font-size: 0.85em; color: #444; border-top: 1px solid #999; margin-top: 2em; }
"""


def _sort_value(cell: layouts.Cell) -> str:
    if cell.sort is None:
        return "" if cell.text in ("–", "") else cell.text
    if isinstance(cell.sort, float):
        return repr(cell.sort)
    return str(cell.sort)


def table_html(t: Table, table_id: str) -> list[str]:
    out = [f"<h2>{html.escape(t.title)}</h2>", f'<table class="sortable" id="{table_id}">', "<thead><tr>"]
    out += [f"<th>{html.escape(h)}</th>" for h in t.header]
    out += ["</tr></thead>", "<tbody>"]
    for row in t.rows:
        cells = []
        for c in row:
            cls = f' class="{c.style}"' if c.style and c.text not in ("–", "") else ""
            cells.append(f'<td{cls} data-sort="{html.escape(_sort_value(c))}">{html.escape(c.text)}</td>')
        out.append("<tr>" + "".join(cells) + "</tr>")
    out += ["</tbody>", "</table>"]
    out += [f'<p class="note">{html.escape(n)}</p>' for n in t.notes]
    return out


def _png_data(draw, records: list[dict]) -> str | None:
    with tempfile.TemporaryDirectory() as tmp:
        try:
            path = draw(records, Path(tmp) / "plot.png")
        except ValueError:
            return None
        return base64.b64encode(path.read_bytes()).decode("ascii")


def _figure_data(fig) -> str:
    from o3bench.leaderboard.plots import png_bytes

    return base64.b64encode(png_bytes(fig, dpi=90)).decode("ascii")


def plots(records: list[dict], aggregates: tuple[dict, dict] | None = None,
          curve_pngs: list[tuple[str, str, bytes]] | None = None) -> list[tuple[str, str]]:
    """(caption, base64 PNG) of every plot the records allow; ``aggregates`` (the bootstrap settings
    and ``stats.aggregates``' output the page's table shows): add the interval figure and the
    performance profiles, drawn from those very numbers. ``curve_pngs``: the records'
    ``plots.learning_curve_pngs``, where the caller already drew them."""
    from o3bench.leaderboard.plots import budget_sweep, learning_curve_pngs, reward_cost_scatter, rliable_figures

    out = []
    for caption, draw in (("Reward against cost per task (safe iff normalized cost ≤ 1)", reward_cost_scatter),
                          ("Budget sweep: entries evaluated at several cost limits", budget_sweep)):
        data = _png_data(draw, records)
        if data is not None:
            out.append((caption, data))
    if aggregates is not None:
        bootstrap, agg = aggregates
        out += [(caption, _figure_data(fig))
                for _, caption, fig in rliable_figures(records, bootstrap["reps"], bootstrap["seed"], agg)]
    curve_pngs = learning_curve_pngs(records) if curve_pngs is None else curve_pngs
    out += [(caption, base64.b64encode(data).decode("ascii")) for _, caption, data in curve_pngs]
    return out


def _aggregate_table(records: list[dict], reps: int, seed: int) -> tuple[Table, dict] | None:
    """The aggregates' table and the numbers in it (``stats.aggregates``), or None."""
    from o3bench.leaderboard import stats

    m = stats.score_matrices(records)
    if not m.cells:
        return None
    agg = stats.aggregates(m, reps, seed)
    rows = []
    for lb, rank in stats.ranked_by_iqm(agg):
        row = [layouts.Cell(str(rank), None, rank), layouts.Cell(lb, None, lb)]
        for name in (*stats.METRICS, "safety_rate"):
            point, low, high = agg[lb][name]
            row.append(layouts.Cell(f"{point:.3f} [{low:.3f}, {high:.3f}]", None, point))
        rows.append(row)
    table = Table(f"Aggregates ({stats.SCORE})", ["rank", "algorithm", "mean", "median", "IQM", "optimality gap",
                                                   "safety rate"],
                  rows, [f"95 % stratified-bootstrap intervals, {reps} resamples, seed {seed} (rliable), over "
                         f"{len(m.cells)} (task, limit) cell(s). Rank: by IQM, shared where the IQM intervals "
                         "overlap."] + (["Left out: " + "; ".join(m.dropped)] if m.dropped else []))
    return table, agg


def render_html(records: list[dict], kappa: float | None = None, published: list | None = None,
                prov: footer.Provenance | None = None, bootstrap: dict | None = None,
                with_plots: bool = True, curve_pngs: list[tuple[str, str, bytes]] | None = None) -> str:
    prov = prov or footer.collect(records)
    groups: list[tuple[str, list[Table]]] = [
        ("summary", layouts.tables(records, "summary")),
        ("dsrl", layouts.tables(records, "dsrl", published=published)),
        ("o3srl", layouts.tables(records, "o3srl", kappa, published)),
        ("limit", layouts.tables(records, "limit", published=published)),
        ("budget", layouts.tables(records, "budget", published=published)),
    ]
    own = [r for r in records if not r.get("external")]
    aggregates = None
    if bootstrap:
        found = _aggregate_table(own, bootstrap["reps"], bootstrap["seed"])
        if found is not None:
            groups.insert(1, ("aggregates", [found[0]]))
            aggregates = (bootstrap, found[1])
    body = ["<h1>o3bench leaderboard</h1>",
            '<p class="note">Normalized reward (higher is better) and normalized cost (safe iff ≤ 1). Click a column '
            "header to sort by it. Bold: safe; grey: unsafe; blue: the best safe entry; italic: published numbers "
            "(on DSRL's data, never ranked).</p>"]
    for name, ts in groups:
        for i, t in enumerate(ts):
            body += table_html(t, f"{name}-{i}")
    if with_plots:
        for i, (caption, data) in enumerate(plots(own, aggregates, curve_pngs)):
            body += [f"<h2>{html.escape(caption)}</h2>",
                     f'<img class="plot" id="plot-{i}" alt="{html.escape(caption)}" src="data:image/png;base64,{data}">']
    body += ["<footer>", "<h2>Provenance</h2>", "<ul>"]
    body += [f"<li>{html.escape(line)}</li>" for line in footer.lines(prov)]
    body += ["</ul>", "</footer>"]
    head = ['<!DOCTYPE html>', '<html lang="en">', "<head>", '<meta charset="utf-8">',
            # No network: the empty icon stops the browser from asking for /favicon.ico.
            '<link rel="icon" href="data:,">',
            '<meta http-equiv="Content-Security-Policy" content="default-src \'none\'; img-src data:; '
            "style-src 'unsafe-inline'; script-src 'unsafe-inline'\">",
            "<title>o3bench leaderboard</title>", f"<style>{STYLE}</style>", "</head>", "<body>"]
    return "\n".join(head + body + [f"<script>{SORT_SCRIPT}</script>", "</body>", "</html>"]) + "\n"
