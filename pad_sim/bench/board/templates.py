# ruff: noqa: E501  (HTML templates: long lines are markup, not code)
"""The board's Jinja2 templates, CSS and JavaScript (kept in Python so every install, wheel or
editable, carries them; nothing is fetched from a CDN: the pages work offline)."""

CSS = """
body { font: 14px/1.4 system-ui, -apple-system, "DejaVu Sans", sans-serif; margin: 0 1.5em 2em;
       color: #1d1d1f; }
header { border-bottom: 1px solid #ddd; margin-bottom: 1em; }
h1 { font-size: 1.4em; margin: .6em 0 .2em; } h2 { font-size: 1.15em; margin-top: 1.6em; }
nav a { margin-right: 1em; }
code, .cmd { font-family: "DejaVu Sans Mono", monospace; font-size: 12px; }
.cmd { background: #f4f4f6; padding: .4em .6em; display: block; overflow-x: auto; }
table { border-collapse: collapse; margin: .5em 0; }
th, td { border-bottom: 1px solid #e3e3e8; padding: 3px 6px; text-align: right;
         white-space: nowrap; }
th { background: #f4f4f6; position: sticky; top: 0; }
th.sortable { cursor: pointer; user-select: none; }
th.sortable::after { content: " \\2195"; color: #999; }
th.asc::after { content: " \\2191"; color: #000; } th.desc::after { content: " \\2193"; color: #000; }
td.l, th.l { text-align: left; }
tr.bad td { background: #fff1f0; }
.ci { color: #777; font-size: 12px; }
.filters label { margin-right: 1em; }
.muted { color: #777; }
.wrap { overflow-x: auto; }
.pair { display: flex; gap: 1.5em; flex-wrap: wrap; }
.pair > div { flex: 1 1 420px; }
video, img.frame { max-width: 100%; border: 1px solid #ddd; }
img.strip { max-width: 100%; border: 1px solid #ddd; }
.tag { display: inline-block; padding: 0 6px; border-radius: 8px; background: #eee;
       font-size: 12px; }
.tag.collision, .tag.collision_at_fault, .tag.off_road { background: #ffd8d6; }
.tag.lane_violation, .tag.wrong_way { background: #ffefc2; }
"""

JS = """
"use strict";
(function () {
  function cellValue(td) {
    const v = td.getAttribute("data-v");
    if (v === null || v === "") { return null; }
    const n = Number(v);
    return Number.isNaN(n) ? v.toLowerCase() : n;
  }
  function sortTable(table, col, th) {
    const body = table.tBodies[0];
    const asc = !th.classList.contains("asc");
    table.querySelectorAll("th").forEach(function (h) { h.classList.remove("asc", "desc"); });
    th.classList.add(asc ? "asc" : "desc");
    const rows = Array.prototype.slice.call(body.rows);
    rows.sort(function (a, b) {
      const x = cellValue(a.cells[col]), y = cellValue(b.cells[col]);
      if (x === y) { return 0; }
      if (x === null) { return 1; }
      if (y === null) { return -1; }
      return (x < y ? -1 : 1) * (asc ? 1 : -1);
    });
    rows.forEach(function (r) { body.appendChild(r); });
  }
  function applyFilters() {
    const f = {};
    document.querySelectorAll("select.filter").forEach(function (s) { f[s.name] = s.value; });
    document.querySelectorAll("table.filtered").forEach(function (table) {
      let shown = 0;
      Array.prototype.forEach.call(table.tBodies[0].rows, function (r) {
        let ok = true;
        Object.keys(f).forEach(function (k) {
          const want = f[k], have = r.getAttribute("data-" + k);
          if (have === null) { return; }
          if (k === "scenario" && table.classList.contains("summary")) {
            if (have !== want) { ok = false; }
          } else if (want !== "*" && want !== "all" && have !== want) { ok = false; }
        });
        r.hidden = !ok;
        if (ok) { shown += 1; }
      });
      const counter = document.getElementById(table.id + "-count");
      if (counter) { counter.textContent = String(shown); }
    });
  }
  function showPair() {
    document.querySelectorAll("select.side").forEach(function (s) {
      document.querySelectorAll("[data-side='" + s.name + "']").forEach(function (d) {
        d.hidden = d.getAttribute("data-agent") !== s.value;
        if (d.hidden) { d.querySelectorAll("video").forEach(function (v) { v.pause(); }); }
      });
    });
  }
  document.querySelectorAll("table.sortable").forEach(function (table) {
    table.querySelectorAll("th.sortable").forEach(function (th, i) {
      th.addEventListener("click", function () { sortTable(table, th.cellIndex, th); });
    });
  });
  document.querySelectorAll("select.filter").forEach(function (s) {
    s.addEventListener("change", applyFilters);
  });
  document.querySelectorAll("select.side").forEach(function (s) {
    s.addEventListener("change", showPair);
  });
  applyFilters();
  showPair();
  document.body.setAttribute("data-board-ready", "1");
})();
"""

BASE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<link rel="icon" href="data:,">
<title>{% block title %}PAD results{% endblock %}</title>
<link rel="stylesheet" href="{{ root }}static/board.css">
</head><body>
<header><h1>{% block heading %}PAD results board{% endblock %}</h1>
<nav><a href="{{ root }}index.html">summary</a><a href="{{ root }}episodes.html">episodes</a>
<a href="{{ root }}compare.html">side by side</a><a href="{{ root }}gallery.html">failure gallery</a>
<a href="{{ root }}../report.md">report.md</a></nav></header>
{% block body %}{% endblock %}
<script src="{{ root }}static/board.js"></script>
</body></html>
"""

FILTERS = """{% macro filters(agents, modes, families, summary=False) %}
<p class="filters">
<label>agent <select class="filter" name="agent"><option value="*">all agents</option>
{% for a in agents %}<option value="{{ a }}">{{ a }}</option>{% endfor %}</select></label>
<label>mode <select class="filter" name="mode"><option value="*">all modes</option>
{% for m in modes %}<option value="{{ m }}">{{ m }}</option>{% endfor %}</select></label>
<label>family <select class="filter" name="scenario">
<option value="all">{{ "all families (pooled)" if summary else "all families" }}</option>
{% for f in families %}<option value="{{ f }}">{{ f }}</option>{% endfor %}</select></label>
</p>
{% endmacro %}"""

INDEX = """{% extends "base.html" %}{% from "filters.html" import filters %}
{% block body %}
{% if command %}<p>Command:</p><code class="cmd">{{ command }}</code>{% endif %}
<p>{{ n_records }} records ({{ n_ok }} ok, {{ n_failed }} failed, {{ n_excluded }} excluded) from
<code>records.jsonl</code>. Rates are means over episodes with bootstrap 95% confidence
intervals in brackets (open loop: frame-weighted over the planning frames of expert logs).
Click a column to sort; choose an agent, mode or scenario family to filter.</p>
<h2>Summary (<span id="summary-count">{{ rows | selectattr("scenario", "equalto", "all") | list | length }}</span> rows)</h2>
{{ filters(agents, modes, families, summary=True) }}
<div class="wrap"><table id="summary" class="sortable filtered summary"><thead><tr>
{% for c in columns %}<th class="sortable{{ ' l' if c.left }}" title="{{ c.title }}">{{ c.label }}</th>{% endfor %}
</tr></thead><tbody>
{% for r in rows %}<tr data-agent="{{ r.agent }}" data-mode="{{ r.mode }}" data-scenario="{{ r.scenario }}"{% if r.scenario != "all" %} hidden{% endif %}>
{% for c in columns %}{% set cell = r.cells[loop.index0] %}<td class="{{ 'l' if c.left }}" data-v="{{ cell.v }}">{{ cell.text | safe }}</td>{% endfor %}
</tr>
{% endfor %}</tbody></table></div>
<h2>Plots</h2>
<p><img class="frame" src="../rates.png" alt="collision and lane-violation rates with 95% CIs"></p>
{% if open_vs_closed %}<p><img class="frame" src="../open_vs_closed.png" alt="open loop vs closed loop per agent"></p>
<p>{{ open_vs_closed_text }}</p>{% else %}<p class="muted">{{ open_vs_closed_text }}</p>{% endif %}
{% if reactive %}<h2>Reactive vs non-reactive traffic</h2>
<p>Traffic divergence: how far the other vehicles departed from the expert log that
non-reactive traffic replays (matched by vehicle id). With no vehicle departed, the agent met
the replay's traffic exactly and both modes give the same episode.</p>
<table class="sortable"><thead><tr><th class="sortable l">agent</th><th class="sortable">pairs</th>
<th class="sortable">identical metrics</th><th class="sortable">no vehicle departed &gt; {{ threshold }} m</th>
<th class="sortable">share of vehicles departed</th><th class="sortable">mean divergence [m]</th>
<th class="sortable">max divergence [m]</th></tr></thead><tbody>
{% for r in reactive %}<tr><td class="l" data-v="{{ r.agent }}">{{ r.agent }}</td><td data-v="{{ r.pairs }}">{{ r.pairs }}</td>
<td data-v="{{ r.identical }}">{{ r.identical }}</td><td data-v="{{ r.quiet }}">{{ r.quiet }}</td>
<td data-v="{{ r.departed_share if r.departed_share is not none }}">{{ fmt(r.departed_share) }}</td>
<td data-v="{{ r.divergence_mean_m if r.divergence_mean_m is not none }}">{{ fmt(r.divergence_mean_m, 2) }}</td>
<td data-v="{{ r.divergence_max_m if r.divergence_max_m is not none }}">{{ fmt(r.divergence_max_m, 2) }}</td></tr>
{% endfor %}</tbody></table>{% endif %}
{% endblock %}"""

EPISODES = """{% extends "base.html" %}{% from "filters.html" import filters %}
{% block title %}PAD episodes{% endblock %}{% block heading %}Episodes{% endblock %}
{% block body %}
<p><span id="episodes-count">{{ episodes | length }}</span> episodes shown. Rows in red collided
or left the road.</p>
{{ filters(agents, modes, families) }}
<table id="episodes" class="sortable filtered"><thead><tr>
<th class="sortable l">agent</th><th class="sortable l">mode</th><th class="sortable l">family</th>
<th class="sortable">seed</th><th class="sortable l">status</th><th class="sortable">collision</th>
<th class="sortable">off-road</th><th class="sortable">lane viol.</th><th class="sortable">L2 at 3 s [m]</th>
<th class="sortable">progress ratio</th><th class="sortable">score</th><th class="sortable">vehicles departed</th>
<th class="l">video</th></tr></thead><tbody>
{% for e in episodes %}<tr data-agent="{{ e.agent }}" data-mode="{{ e.mode }}" data-scenario="{{ e.scenario }}"{% if e.bad %} class="bad"{% endif %}>
<td class="l" data-v="{{ e.agent }}"><a href="{{ e.page }}">{{ e.agent }}</a></td><td class="l" data-v="{{ e.mode }}">{{ e.mode }}</td>
<td class="l" data-v="{{ e.scenario }}">{{ e.scenario }}</td><td data-v="{{ e.seed }}">{{ e.seed }}</td><td class="l" data-v="{{ e.status }}">{{ e.status }}</td>
{% for v in e.cols %}<td data-v="{{ v.v }}">{{ v.text }}</td>{% endfor %}
<td class="l">{% if e.video %}<a href="{{ e.page }}">&#9654;</a>{% endif %}</td></tr>
{% endfor %}</tbody></table>
{% endblock %}"""

EPISODE = """{% extends "base.html" %}
{% block title %}{{ r.key }}{% endblock %}
{% block heading %}{{ r.agent }} &middot; {{ r.mode }} &middot; {{ r.scenario }} seed {{ r.seed }}{% endblock %}
{% block body %}
<p>Status: <b>{{ r.status }}</b>{% if r.error %} &mdash; {{ r.error }}{% endif %}.
{% if compare %}<a href="{{ compare }}">Other agents on this seed, side by side</a>.{% endif %}</p>
{% if video %}<p><video controls preload="metadata" src="{{ video }}"></video></p>
{% elif r.mode != "open" %}<p class="muted">No video of this episode (run with --videos K or --videos failures).</p>{% endif %}
{% if strip %}<h2>The last seconds</h2><p><img class="strip" src="{{ strip }}" alt="failure strip"></p>{% endif %}
{% if timeline %}<h2>Timeline</h2>{{ timeline | safe }}
<p>{% for e in events %}<span class="tag {{ e.event }}">{{ e.event | replace("_", " ") }} {{ "%.1f" | format(e.start_s) }}{% if e.end_s > e.start_s %}&ndash;{{ "%.1f" | format(e.end_s) }}{% endif %} s</span> {% else %}<span class="muted">no events</span>{% endfor %}</p>{% endif %}
<h2>Metrics</h2>
<table><tbody>{% for k, v in metrics %}<tr><td class="l"><code>{{ k }}</code></td><td>{{ v }}</td></tr>{% endfor %}</tbody></table>
{% if stats %}<h2>Compute (means over plans)</h2>
<table><tbody>{% for k, v in stats %}<tr><td class="l"><code>{{ k }}</code></td><td>{{ v }}</td></tr>{% endfor %}</tbody></table>{% endif %}
{% endblock %}"""

COMPARE_INDEX = """{% extends "base.html" %}
{% block title %}PAD side by side{% endblock %}{% block heading %}Two agents, same seed{% endblock %}
{% block body %}
<p>Each page shows two agents (chosen on the page) on the same scenario, seed and mode.</p>
<table class="sortable"><thead><tr><th class="sortable l">mode</th><th class="sortable l">family</th>
<th class="sortable">seed</th><th class="sortable">agents</th><th class="sortable">videos</th></tr></thead><tbody>
{% for c in pages %}<tr><td class="l" data-v="{{ c.mode }}"><a href="{{ c.href }}">{{ c.mode }}</a></td>
<td class="l" data-v="{{ c.scenario }}">{{ c.scenario }}</td><td data-v="{{ c.seed }}">{{ c.seed }}</td>
<td data-v="{{ c.n }}">{{ c.n }}</td><td data-v="{{ c.videos }}">{{ c.videos }}</td></tr>
{% endfor %}</tbody></table>
{% endblock %}"""

COMPARE = """{% extends "base.html" %}
{% block title %}{{ mode }} {{ scenario }} seed {{ seed }}{% endblock %}
{% block heading %}{{ mode }} &middot; {{ scenario }} seed {{ seed }}: side by side{% endblock %}
{% block body %}
<div class="pair">
{% for side, default in (("left", left), ("right", right)) %}<div>
<label>{{ side }}: <select class="side" name="{{ side }}">
{% for p in panels %}<option value="{{ p.agent }}"{% if p.agent == default %} selected{% endif %}>{{ p.agent }}</option>{% endfor %}
</select></label>
{% for p in panels %}<div data-side="{{ side }}" data-agent="{{ p.agent }}"{% if p.agent != default %} hidden{% endif %}>
<h2><a href="{{ p.page }}">{{ p.agent }}</a></h2>
{% if p.video %}<video controls preload="metadata" src="{{ p.video }}"></video>
{% elif p.strip %}<img class="strip" src="{{ p.strip }}" alt="last seconds">
{% else %}<p class="muted">no video (run with --videos K)</p>{% endif %}
<table><tbody>{% for k, v in p.metrics %}<tr><td class="l">{{ k }}</td><td>{{ v }}</td></tr>{% endfor %}</tbody></table>
</div>{% endfor %}
</div>{% endfor %}
</div>
{% endblock %}"""

GALLERY = """{% extends "base.html" %}
{% block title %}PAD failure gallery{% endblock %}{% block heading %}Failure gallery{% endblock %}
{% block body %}
<p>Closed-loop episodes that collided or left the road: the last seconds, one panel per plan
(what the agent saw and planned; the vehicle it hit outlined in red).</p>
{% for agent, entries in groups %}<h2>{{ agent }} ({{ entries | length }})</h2>
{% for e in entries %}<p><a href="{{ e.page }}">{{ e.mode }}, {{ e.scenario }} seed {{ e.seed }}</a>:
{{ e.what | join(", ") }}{% if e.video %} &middot; <a href="{{ e.video }}">video</a>{% endif %}</p>
{% if e.strip %}<p><img class="strip" src="{{ e.strip }}" alt="{{ e.stem }}"></p>{% endif %}
{% endfor %}{% else %}<p>No closed-loop episode collided or left the road.</p>{% endfor %}
{% endblock %}"""

TEMPLATES = {"base.html": BASE, "filters.html": FILTERS, "index.html": INDEX,
             "episodes.html": EPISODES, "episode.html": EPISODE,
             "compare_index.html": COMPARE_INDEX, "compare.html": COMPARE,
             "gallery.html": GALLERY}
