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
.viewer canvas { border: 1px solid #ddd; max-width: 100%; display: block; }
.viewer .controls { margin: .4em 0; display: flex; gap: .5em; align-items: center; flex-wrap: wrap; }
.viewer #scrubber { flex: 1 1 300px; }
.hists { display: flex; flex-wrap: wrap; gap: 1em; }
figure.hist { margin: 0; } figure.hist figcaption { font-size: 12px; }
tr.discordant td { background: #fff6e0; }
"""

JS = r"""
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
  function filterSelects() { return Array.prototype.slice.call(document.querySelectorAll("select.filter")); }
  function param(s) { return s.getAttribute("data-param") || s.name; }
  function currentFilters() {
    const f = {};
    filterSelects().forEach(function (s) { f[s.name] = s.value; });
    return f;
  }
  // does an item with attributes get(k) pass the filters f? (outcome: a list of flags)
  function passes(f, get, summary) {
    return Object.keys(f).every(function (k) {
      const want = f[k], have = get(k);
      if (have === null || have === undefined) { return true; }
      if (k === "scenario" && summary) { return have === want; }
      if (want === "*" || want === "all") { return true; }
      if (k === "outcome") { return String(have).split(" ").indexOf(want) >= 0; }
      return have === want;
    });
  }
  function writeUrl(f) {
    const q = new URLSearchParams(location.search);
    filterSelects().forEach(function (s) {
      const dflt = s.options.length ? s.options[0].value : "";
      if (s.value === dflt) { q.delete(param(s)); } else { q.set(param(s), s.value); }
    });
    const text = q.toString();
    try { history.replaceState(null, "", (text ? "?" + text : location.pathname) + location.hash); }
    catch (err) { /* a browser that refuses to rewrite a file URL keeps the old one */ }
    // the filters travel with the links between pages that share them
    document.querySelectorAll("a.keep-filters").forEach(function (a) {
      const base = a.getAttribute("href").split("?")[0];
      a.setAttribute("href", base + (text ? "?" + text : ""));
    });
  }
  function histograms(f) {
    const src = document.getElementById("hist-data");
    if (!src) { return; }
    const H = JSON.parse(src.textContent);
    const shown = H.episodes.filter(function (e) {
      return passes(f, function (k) { return e[k]; }, false);
    });
    const count = document.getElementById("hist-count");
    if (count) { count.textContent = String(shown.length); }
    H.bins.forEach(function (b) {
      const fig = document.querySelector("figure.hist[data-metric='" + b.metric + "']");
      if (!fig) { return; }
      const n = b.edges.length - 1, lo = b.edges[0], hi = b.edges[n];
      const counts = new Array(n).fill(0);
      let total = 0;
      shown.forEach(function (e) {
        const v = e.m[b.metric];
        if (v === null || v === undefined || v < lo || v > hi) { return; }
        const i = hi === lo ? n - 1 : Math.min(Math.floor((v - lo) / (hi - lo) * n), n - 1);
        counts[i] += 1; total += 1;
      });
      fig.setAttribute("data-counts", counts.join(","));
      fig.setAttribute("data-n", String(total));
      const W = 220, Hh = 70, pad = 2, top = Math.max(1, Math.max.apply(null, counts));
      const bw = W / n;
      let svg = '<svg xmlns="http://www.w3.org/2000/svg" width="' + W + '" height="' + (Hh + 14) + '" role="img">';
      svg += '<rect x="0" y="0" width="' + W + '" height="' + Hh + '" fill="#fafafa" stroke="#ddd"/>';
      counts.forEach(function (c, i) {
        const h = (Hh - pad) * c / top;
        svg += '<rect x="' + (i * bw + 1).toFixed(1) + '" y="' + (Hh - h).toFixed(1) + '" width="' +
          Math.max(bw - 2, 1).toFixed(1) + '" height="' + h.toFixed(1) + '" fill="#1f6fd1"><title>' +
          b.edges[i].toPrecision(3) + ' to ' + b.edges[i + 1].toPrecision(3) + ': ' + c + '</title></rect>';
      });
      svg += '<text x="0" y="' + (Hh + 12) + '" font-size="10">' + lo.toPrecision(3) + '</text>';
      svg += '<text x="' + W + '" y="' + (Hh + 12) + '" font-size="10" text-anchor="end">' + hi.toPrecision(3) + '</text></svg>';
      fig.querySelector(".plot").innerHTML = svg;
      fig.querySelector(".n").textContent = String(total);
    });
  }
  function applyFilters(fromUser) {
    const f = currentFilters();
    filterSelects().forEach(function (s) { s.setAttribute("data-value", s.value); });
    document.querySelectorAll("table.filtered").forEach(function (table) {
      let shown = 0;
      const summary = table.classList.contains("summary");
      Array.prototype.forEach.call(table.tBodies[0].rows, function (r) {
        const ok = passes(f, function (k) { return r.getAttribute("data-" + k); }, summary);
        r.hidden = !ok;
        if (ok) { shown += 1; }
      });
      const counter = document.getElementById(table.id + "-count");
      if (counter) { counter.textContent = String(shown); }
    });
    histograms(f);
    if (fromUser) { writeUrl(f); } else {
      document.querySelectorAll("a.keep-filters").forEach(function (a) {
        const base = a.getAttribute("href").split("?")[0];
        a.setAttribute("href", base + location.search);
      });
    }
  }
  function readUrl() {
    const q = new URLSearchParams(location.search);
    const unknown = [];
    filterSelects().forEach(function (s) {
      if (!q.has(param(s))) { return; }
      const want = q.get(param(s));
      const ok = Array.prototype.some.call(s.options, function (o) { return o.value === want; });
      if (ok) { s.value = want; } else { unknown.push(param(s) + "=" + want); }
    });
    const note = document.getElementById("filter-note");
    if (note && unknown.length) {
      note.hidden = false;
      note.textContent = "Ignored filters that match no choice on this page: " + unknown.join(", ");
    }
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
    table.querySelectorAll("th.sortable").forEach(function (th) {
      th.addEventListener("click", function () { sortTable(table, th.cellIndex, th); });
    });
  });
  filterSelects().forEach(function (s) {
    s.addEventListener("change", function () { applyFilters(true); });
  });
  document.querySelectorAll("select.side").forEach(function (s) {
    s.addEventListener("change", showPair);
  });
  readUrl();
  applyFilters(false);
  showPair();
  document.body.setAttribute("data-board-ready", "1");
})();
"""

ERRORS_JS = """
(function () {
  // every uncaught error, failed resource and console.error, written where a DOM dump sees it
  const seen = [];
  function note(text) {
    seen.push(String(text));
    document.documentElement.setAttribute("data-page-errors", JSON.stringify(seen));
  }
  document.documentElement.setAttribute("data-page-errors", "[]");
  window.addEventListener("error", function (e) {
    if (e.target && e.target !== window && (e.target.src || e.target.href)) {
      note("failed to load " + (e.target.src || e.target.href));
    } else { note(e.message); }
  }, true);
  window.addEventListener("unhandledrejection", function (e) { note("unhandled rejection: " + e.reason); });
  const original = console.error;
  console.error = function () {
    note(Array.prototype.join.call(arguments, " "));
    return original.apply(console, arguments);
  };
})();
"""

BASE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<link rel="icon" href="data:,">
<title>{% block title %}PAD results{% endblock %}</title>
<script>{{ errors_js | safe }}</script>
<link rel="stylesheet" href="{{ root }}static/board.css">
</head><body>
<header><h1>{% block heading %}PAD results board{% endblock %}</h1>
<nav><a class="keep-filters" href="{{ root }}index.html">summary</a><a class="keep-filters" href="{{ root }}episodes.html">episodes</a>
<a href="{{ root }}compare.html">side by side</a><a href="{{ root }}gallery.html">failure gallery</a>
<a href="{{ root }}../report.md">report.md</a></nav></header>
{% block body %}{% endblock %}
<script src="{{ root }}static/board.js"></script>
{% block scripts %}{% endblock %}
</body></html>
"""

FILTERS = """{% macro filters(agents, modes, families, summary=False, outcomes=None) %}
<p class="filters">
<label>agent <select class="filter" name="agent"><option value="*">all agents</option>
{% for a in agents %}<option value="{{ a }}">{{ a }}</option>{% endfor %}</select></label>
<label>mode <select class="filter" name="mode"><option value="*">all modes</option>
{% for m in modes %}<option value="{{ m }}">{{ m }}</option>{% endfor %}</select></label>
<label>family <select class="filter" name="scenario" data-param="family">
<option value="all">{{ "all families (pooled)" if summary else "all families" }}</option>
{% for f in families %}<option value="{{ f }}">{{ f }}</option>{% endfor %}</select></label>
{% if outcomes %}<label>outcome <select class="filter" name="outcome"><option value="*">any outcome</option>
{% for value, title in outcomes %}<option value="{{ value }}">{{ title }}</option>{% endfor %}</select></label>{% endif %}
</p>
<p id="filter-note" class="muted" hidden></p>
{% endmacro %}"""

INDEX = """{% extends "base.html" %}{% from "filters.html" import filters %}
{% block body %}
{% if command %}<p>Command:</p><code class="cmd">{{ command }}</code>{% endif %}
<p>{{ n_records }} records ({{ n_ok }} ok, {{ n_failed }} failed, {{ n_excluded }} excluded) from
<code>records.jsonl</code>. Rates are means over episodes with bootstrap 95% confidence
intervals in brackets (open loop: frame-weighted over the planning frames of expert logs).
Click a column to sort; choose an agent, mode, scenario family or outcome to filter (the
filters are kept in the page's address, so a filtered view can be linked).</p>
<h2>Summary (<span id="summary-count">{{ rows | selectattr("scenario", "equalto", "all") | list | length }}</span> rows)</h2>
{{ filters(agents, modes, families, summary=True, outcomes=outcomes) }}
<div class="wrap"><table id="summary" class="sortable filtered summary"><thead><tr>
{% for c in columns %}<th class="sortable{{ ' l' if c.left }}" title="{{ c.title }}">{{ c.label }}</th>{% endfor %}
</tr></thead><tbody>
{% for r in rows %}<tr data-agent="{{ r.agent }}" data-mode="{{ r.mode }}" data-scenario="{{ r.scenario }}"{% if r.scenario != "all" %} hidden{% endif %}>
{% for c in columns %}{% set cell = r.cells[loop.index0] %}<td class="{{ 'l' if c.left }}" data-v="{{ cell.v }}">{{ cell.text | safe }}</td>{% endfor %}
</tr>
{% endfor %}</tbody></table></div>
<h2>Per-episode distributions (<span id="hist-count">{{ n_hist }}</span> episodes)</h2>
<p>One histogram per metric over the episodes the filters select (the outcome filter applies
here and on the episodes page, not to the summary's pooled rows); the bins are fixed over all
episodes of the run. <a class="keep-filters" href="episodes.html">These episodes</a>.</p>
<div class="hists">{% for b in hist_bins %}<figure class="hist" data-metric="{{ b.metric }}">
<figcaption>{{ b.title }}{% if b.unit %} [{{ b.unit }}]{% endif %} (n = <span class="n">0</span>)</figcaption>
<div class="plot"></div></figure>{% else %}<p class="muted">No episode holds a plotted metric.</p>{% endfor %}</div>
<script type="application/json" id="hist-data">{{ hist_json | safe }}</script>
<h2>Plots</h2>
{% if rates_png %}<p><img class="frame" src="../rates.png" alt="collision and lane-violation rates with 95% CIs"></p>
{% else %}<p class="muted">No rates.png in the run folder (the report writes it).</p>{% endif %}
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
or left the road. Outcomes: {{ outcome_doc }}</p>
{{ filters(agents, modes, families, outcomes=outcomes) }}
<table id="episodes" class="sortable filtered"><thead><tr>
<th class="sortable l">agent</th><th class="sortable l">mode</th><th class="sortable l">family</th>
<th class="sortable">seed</th><th class="sortable l">status</th><th class="sortable l">outcome</th><th class="sortable">collision</th>
<th class="sortable">off-road</th><th class="sortable">lane viol.</th><th class="sortable">L2 at 3 s [m]</th>
<th class="sortable">progress ratio</th><th class="sortable">score</th><th class="sortable">vehicles departed</th>
<th class="l">video</th></tr></thead><tbody>
{% for e in episodes %}<tr data-agent="{{ e.agent }}" data-mode="{{ e.mode }}" data-scenario="{{ e.scenario }}" data-outcome="{{ e.outcome | join(' ') }}" data-key="{{ e.record.key }}"{% if e.bad %} class="bad"{% endif %}>
<td class="l" data-v="{{ e.agent }}"><a href="{{ e.page }}">{{ e.agent }}</a></td><td class="l" data-v="{{ e.mode }}">{{ e.mode }}</td>
<td class="l" data-v="{{ e.scenario }}">{{ e.scenario }}</td><td data-v="{{ e.seed }}">{{ e.seed }}</td><td class="l" data-v="{{ e.status }}">{{ e.status }}</td>
<td class="l" data-v="{{ e.outcome | join(' ') }}">{{ e.outcome | join(', ') | replace('-', ' ') }}</td>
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
{% if viewer %}<h2>Step through (10 Hz)</h2>
<div id="viewer" class="viewer">
<canvas id="view" width="760" height="400" aria-label="the episode at the current step"></canvas>
<div class="controls"><button id="prev" type="button" title="one step back (left arrow)">&#9664;</button>
<button id="play" type="button" title="play / pause (space)">play</button>
<button id="next" type="button" title="one step on (right arrow)">&#9654;</button>
<input id="scrubber" type="range" min="0" max="{{ viewer.steps - 1 }}" step="1" value="0" aria-label="simulation step">
{% if viewer.layers and viewer.layers.attention %}<label><input id="show-attention" type="checkbox" checked> attention</label>{% endif %}
{% if viewer.layers and viewer.layers.cost %}<label><input id="show-cost" type="checkbox" checked> cost slice{% if viewer.layers.cost_range %} ({{ "%.3g" | format(viewer.layers.cost_range[0]) }} blue to {{ "%.3g" | format(viewer.layers.cost_range[1]) }} yellow){% endif %}</label>{% endif %}
</div>
<canvas id="timeline" width="760" height="72" aria-label="events over the episode; click to seek"></canvas>
<p id="readout" class="muted"></p>
<p class="muted">Ego blue (red while colliding), other vehicles grey (the one hit outlined in red), the plan in force green
{%- if viewer.layers %}, the plan's {{ "attention mask (orange)" if viewer.layers.attention }}{{ " and " if viewer.layers.attention and viewer.layers.cost }}{{ "cost slice" if viewer.layers.cost }} in its ego frame{% else %}; no attention mask or cost slice in this run{% endif %}.
Keys: left / right one step (shift: ten), space play / pause, home / end. <code>?step=K</code> in the address opens step K.</p>
</div>
{% elif no_log %}<p class="muted no-log">No episode log for this episode: {{ no_log }}</p>{% endif %}
{% if video %}<p><video controls preload="metadata" src="{{ video }}"></video></p>
{% elif r.mode != "open" %}<p class="muted">No video of this episode (run with --videos K or --videos failures).</p>{% endif %}
{% if strip %}<h2>The last seconds</h2><p><img class="strip" src="{{ strip }}" alt="failure strip"></p>{% endif %}
{% if timeline %}<h2>Timeline</h2>{{ timeline | safe }}
<p>{% for e in events %}<span class="tag {{ e.event }}">{{ e.event | replace("_", " ") }} {{ "%.1f" | format(e.start_s) }}{% if e.end_s > e.start_s %}&ndash;{{ "%.1f" | format(e.end_s) }}{% endif %} s</span> {% else %}<span class="muted">no events</span>{% endfor %}</p>{% endif %}
<h2>Metrics</h2>
<table><tbody>{% for k, v in metrics %}<tr><td class="l"><code>{{ k }}</code></td><td>{{ v }}</td></tr>{% endfor %}</tbody></table>
{% if stats %}<h2>Compute (means over plans)</h2>
<table><tbody>{% for k, v in stats %}<tr><td class="l"><code>{{ k }}</code></td><td>{{ v }}</td></tr>{% endfor %}</tbody></table>{% endif %}
{% endblock %}
{% block scripts %}{% if viewer %}<script src="{{ viewer_js }}"></script>
<script src="{{ root }}static/viewer.js"></script>{% endif %}{% endblock %}"""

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

COMPARE_RUNS = """<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<link rel="icon" href="data:,">
<title>PAD runs compared</title>
<script>{{ errors_js | safe }}</script>
<link rel="stylesheet" href="static/board.css">
</head><body>
<header><h1>{{ runs | length }} runs compared, episode by episode</h1></header>
<table><thead><tr><th class="l">run</th><th class="l">folder</th><th>records</th><th class="l">commit</th><th class="l">board</th></tr></thead><tbody>
{% for r in runs %}<tr><td class="l">{{ r.label }}</td><td class="l"><code>{{ r.path }}</code></td><td>{{ r.records }}</td>
<td class="l"><code>{{ r.commits | join(", ") }}</code></td><td class="l">{% if r.board %}<a href="{{ r.board }}">board</a>{% else %}-{% endif %}</td></tr>
{% endfor %}</tbody></table>
<p>Episodes are paired by (agent, mode, scenario, seed) for the agents both runs of a pair hold,
and by (mode, scenario, seed) between the agents only one of them holds. A pair is
<b>discordant</b> when the two outcomes differ (outcome: at fault, collided, off road, stalled, ok,
failed: the first that holds); <i>worse in B</i> when only B's is a failure, <i>better in B</i> when
only A's is. <span id="n-discordant">{{ n_discordant }}</span> of <span id="n-pairs">{{ pairs | length }}</span>
pairs are discordant; {{ n_unpaired }} episodes found no partner.</p>
<p class="filters">
<label>runs <select class="filter" name="pair" data-param="runs"><option value="*">every run pair</option>
{% for v in run_pairs %}<option value="{{ v }}">{{ v }}</option>{% endfor %}</select></label>
<label>agents <select class="filter" name="agent"><option value="*">every agent pair</option>
{% for v in agent_pairs %}<option value="{{ v }}">{{ v }}</option>{% endfor %}</select></label>
<label>mode <select class="filter" name="mode"><option value="*">all modes</option>
{% for v in modes %}<option value="{{ v }}">{{ v }}</option>{% endfor %}</select></label>
<label>pairs <select class="filter" name="discordant"><option value="*">all pairs</option>
<option value="yes">discordant</option><option value="no">concordant</option></select></label>
</p>
<p id="filter-note" class="muted" hidden></p>
<h2>Summary: discordant pairs per run pair, agents and mode (<span id="summary-count">{{ summary | length }}</span> rows)</h2>
<table id="summary" class="sortable filtered"><thead><tr><th class="sortable l">run A vs B</th>
<th class="sortable l">agents</th><th class="sortable l">mode</th><th class="sortable">pairs</th>
<th class="sortable">discordant</th><th class="sortable">worse in B</th><th class="sortable">better in B</th>
<th class="sortable">other</th><th class="sortable">mean score B - A</th><th class="sortable">unpaired (run pair)</th></tr></thead><tbody>
{% for r in summary %}<tr data-pair="{{ r.run_pair }}" data-agent="{{ r.agent_pair }}" data-mode="{{ r.mode }}">
<td class="l" data-v="{{ r.run_pair }}">{{ r.run_pair }}</td><td class="l" data-v="{{ r.agent_pair }}">{{ r.agent_pair }}</td>
<td class="l" data-v="{{ r.mode }}">{{ r.mode }}</td><td data-v="{{ r.pairs }}">{{ r.pairs }}</td>
<td data-v="{{ r.discordant }}" class="discordant-n">{{ r.discordant }}</td><td data-v="{{ r.worse_in_b }}">{{ r.worse_in_b }}</td>
<td data-v="{{ r.better_in_b }}">{{ r.better_in_b }}</td><td data-v="{{ r.different }}">{{ r.different }}</td>
<td data-v="{{ r.mean_score_diff if r.mean_score_diff is not none }}">{{ fmt(r.mean_score_diff) }}</td><td data-v="{{ r.unpaired }}">{{ r.unpaired }}</td></tr>
{% endfor %}</tbody></table>
<h2>Pairs (<span id="pairs-count">{{ pairs | length }}</span> shown)</h2>
<table id="pairs" class="sortable filtered"><thead><tr><th class="sortable l">run A vs B</th>
<th class="sortable l">agents</th><th class="sortable l">mode</th><th class="sortable l">family</th><th class="sortable">seed</th>
<th class="sortable l">outcome A</th><th class="sortable l">outcome B</th><th class="sortable l">change</th>
<th class="sortable">score A</th><th class="sortable">score B</th><th class="sortable">progress A</th><th class="sortable">progress B</th>
<th class="l">episodes</th></tr></thead><tbody>
{% for p in pairs %}<tr data-pair="{{ p.run_pair }}" data-agent="{{ p.agent_pair }}" data-mode="{{ p.mode }}" data-discordant="{{ 'yes' if p.discordant else 'no' }}" data-keys="{{ p.key_a }} {{ p.key_b }}"{% if p.discordant %} class="discordant"{% endif %}>
<td class="l" data-v="{{ p.run_pair }}">{{ p.run_pair }}</td><td class="l" data-v="{{ p.agent_pair }}">{{ p.agent_pair }}</td>
<td class="l" data-v="{{ p.mode }}">{{ p.mode }}</td><td class="l" data-v="{{ p.scenario }}">{{ p.scenario }}</td><td data-v="{{ p.seed }}">{{ p.seed }}</td>
<td class="l" data-v="{{ p.outcome_a }}">{{ p.outcome_a | replace("-", " ") }}</td><td class="l" data-v="{{ p.outcome_b }}">{{ p.outcome_b | replace("-", " ") }}</td>
<td class="l" data-v="{{ p.change }}">{{ p.change }}</td>
<td data-v="{{ p.score_a if p.score_a is not none }}">{{ fmt(p.score_a) }}</td><td data-v="{{ p.score_b if p.score_b is not none }}">{{ fmt(p.score_b) }}</td>
<td data-v="{{ p.progress_a if p.progress_a is not none }}">{{ fmt(p.progress_a) }}</td><td data-v="{{ p.progress_b if p.progress_b is not none }}">{{ fmt(p.progress_b) }}</td>
<td class="l">{% if p.page_a %}<a href="{{ p.page_a }}">A</a>{% else %}A{% endif %} &middot; {% if p.page_b %}<a href="{{ p.page_b }}">B</a>{% else %}B{% endif %}</td></tr>
{% endfor %}</tbody></table>
<script src="static/board.js"></script>
</body></html>
"""

TEMPLATES = {"base.html": BASE, "compare_runs.html": COMPARE_RUNS, "filters.html": FILTERS, "index.html": INDEX,
             "episodes.html": EPISODES, "episode.html": EPISODE,
             "compare_index.html": COMPARE_INDEX, "compare.html": COMPARE,
             "gallery.html": GALLERY}
