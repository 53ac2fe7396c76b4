# ruff: noqa: E501  (JavaScript: long lines are script, not Python)
"""The episode viewer's script (``board/static/viewer.js``), kept in Python like the templates.

It reads the episode's data (:func:`pad_sim.bench.board.episode_data.episode_data`) from
``window.PAD_EPISODE``, which the page's sibling script ``episodes/<stem>.viewer.js`` sets (a
script, not a JSON file, so the page works from ``file://``), and draws one simulation step on
``canvas#view``: the map, the cost slice and attention mask of the plan in force (when the run
wrote them; checkboxes hide them), the other vehicles (the one the ego hit outlined in red), the
ego (red while colliding) and its plan in force. Under it, ``canvas#timeline`` marks each event's
steps, the plans and the current step. Controls: the range input ``#scrubber``, the buttons
``#prev`` / ``#play`` / ``#next``, and the keys left / right (one step; with shift ten), space
(play / pause), home / end. Playing advances one step per ``dt_s`` (10 Hz).

``?step=K`` in the URL opens the episode at step K, and moving the scrubber writes the step back
there, so a step can be linked. After every drawing the viewer writes its state on
``#viewer``: ``data-step``, ``data-ego`` ("x,y" of the ego, m, 2 decimals), ``data-plan`` (the
plan in force), ``data-layer`` (the layer in force, -1 none), ``data-playing`` and
``data-checksum`` (FNV-1a of the canvas pixels), so a headless browser's DOM dump shows what
was drawn.
"""

VIEWER_JS = r"""
"use strict";
(function () {
  const root = document.getElementById("viewer");
  const D = window.PAD_EPISODE;
  if (!root || !D) { return; }
  const S = D.steps;
  const view = document.getElementById("view");
  const tl = document.getElementById("timeline");
  const scrub = document.getElementById("scrubber");
  const playBtn = document.getElementById("play");
  const readout = document.getElementById("readout");
  const ctx = view.getContext("2d", {willReadFrequently: true});
  const tctx = tl.getContext("2d");
  const ego = D.vehicles.find(function (v) { return v.id === 0; });
  const PX_PER_M = 5;
  const EVENT_ROWS = [["collision", "collision", "#e5322d"],
                      ["collision_at_fault", "at fault", "#9e1b17"],
                      ["off_road", "off road", "#7a0c0c"],
                      ["lane_violation", "lane violation", "#f0a500"],
                      ["wrong_way", "wrong way", "#f06a00"]];
  let step = 0, timer = null;
  const layerImages = {attention: [], cost: []};
  const layers = D.layers;

  function lastAtOrBefore(steps, s) {
    let k = -1;
    for (let i = 0; i < steps.length; i += 1) { if (steps[i] <= s) { k = i; } else { break; } }
    return k;
  }
  function eventAt(name, s) {
    return (D.events[name] || []).some(function (iv) { return iv[0] <= s && s <= iv[1]; });
  }
  function poly(points, close) {
    ctx.beginPath();
    points.forEach(function (p, i) { if (i === 0) { ctx.moveTo(p[0], p[1]); } else { ctx.lineTo(p[0], p[1]); } });
    if (close) { ctx.closePath(); }
  }
  function box(x, y, h, l, w) {
    ctx.save(); ctx.translate(x, y); ctx.rotate(h);
    ctx.beginPath(); ctx.rect(-l / 2, -w / 2, l, w); ctx.restore();
  }
  function drawLayer(kind, k) {
    const img = layerImages[kind][k];
    if (!img || !img.complete || !img.naturalWidth) { return; }
    const g = layers.grid, pose = layers.poses[k];
    if (!pose || pose[0] === null) { return; }
    const rx = (g.x_max_m - g.x_min_m) / img.naturalHeight, ry = 2 * g.y_half_m / img.naturalWidth;
    ctx.save();
    ctx.translate(pose[0], pose[1]); ctx.rotate(pose[2]);
    // image column u -> ego y = y_half - u ry, row v -> ego x = x_max - v rx
    ctx.transform(0, -ry, -rx, 0, g.x_max_m, g.y_half_m);
    ctx.imageSmoothingEnabled = false;
    ctx.drawImage(img, 0, 0);
    ctx.restore();
  }
  function checksum() {
    const px = ctx.getImageData(0, 0, view.width, view.height).data;
    let h = 0x811c9dc5;
    for (let i = 0; i < px.length; i += 1) { h ^= px[i]; h = Math.imul(h, 0x01000193); }
    return (h >>> 0).toString(16);
  }
  function draw() {
    const s = step;
    const cx = ego.x[s], cy = ego.y[s];
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = "#d5dae1"; ctx.fillRect(0, 0, view.width, view.height);
    ctx.setTransform(PX_PER_M, 0, 0, -PX_PER_M, view.width / 2 - PX_PER_M * cx,
                     view.height / 2 + PX_PER_M * cy);
    ctx.lineWidth = 1 / PX_PER_M;
    ctx.fillStyle = "#ffffff";
    D.map.lanes.forEach(function (p) { poly(p, true); ctx.fill(); });
    ctx.strokeStyle = "#555"; ctx.lineWidth = 2 / PX_PER_M;
    D.map.solid.forEach(function (p) { poly(p, false); ctx.stroke(); });
    ctx.strokeStyle = "#999"; ctx.lineWidth = 1 / PX_PER_M; ctx.setLineDash([3 / PX_PER_M, 3 / PX_PER_M]);
    D.map.dashed.forEach(function (p) { poly(p, false); ctx.stroke(); });
    ctx.setLineDash([]);
    if (D.map.route.length) {
      ctx.strokeStyle = "rgba(31,111,209,0.35)"; ctx.lineWidth = 3 / PX_PER_M;
      poly(D.map.route, false); ctx.stroke();
    }
    let layer = -1;
    if (layers) {
      layer = lastAtOrBefore(layers.steps, s);
      if (layer >= 0) {
        if (layers.cost && document.getElementById("show-cost").checked) { drawLayer("cost", layer); }
        if (layers.attention && document.getElementById("show-attention").checked) { drawLayer("attention", layer); }
      }
    }
    const hit = D.hit[String(s)];
    D.vehicles.forEach(function (v) {
      if (v.id === 0 || v.x[s] === null) { return; }
      box(v.x[s], v.y[s], v.h[s], v.length, v.width);
      ctx.fillStyle = "#8e9aab"; ctx.fill();
      ctx.lineWidth = (v.id === hit ? 3 : 1) / PX_PER_M;
      ctx.strokeStyle = v.id === hit ? "#e5322d" : "#4a5361"; ctx.stroke();
    });
    const plan = lastAtOrBefore(D.plans.steps, s);
    if (plan >= 0) {
      const p0 = D.plans.steps[plan];
      const pts = [[ego.x[p0], ego.y[p0]]].concat(D.plans.world[plan]);
      ctx.strokeStyle = "#16a34a"; ctx.lineWidth = 2 / PX_PER_M; poly(pts, false); ctx.stroke();
      ctx.fillStyle = "#16a34a";
      D.plans.world[plan].forEach(function (q) { ctx.beginPath(); ctx.arc(q[0], q[1], 0.6, 0, 2 * Math.PI); ctx.fill(); });
    }
    box(cx, cy, ego.h[s], ego.length, ego.width);
    ctx.fillStyle = eventAt("collision", s) ? "#e5322d" : "#1f6fd1"; ctx.fill();
    ctx.strokeStyle = "#0b2f5b"; ctx.lineWidth = 1 / PX_PER_M; ctx.stroke();
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    const now = EVENT_ROWS.filter(function (e) { return eventAt(e[0], s); }).map(function (e) { return e[1]; });
    const text = "t = " + (s * D.dt_s).toFixed(1) + " s  step " + s + " / " + (S - 1) +
      "  v = " + (ego.v[s] === null ? "-" : ego.v[s].toFixed(1)) + " m/s" + (now.length ? "  " + now.join(", ") : "");
    ctx.fillStyle = "rgba(255,255,255,0.85)"; ctx.fillRect(0, 0, view.width, 22);
    ctx.fillStyle = now.length ? "#9e1b17" : "#1d1d1f"; ctx.font = "13px sans-serif";
    ctx.fillText(text, 8, 16);
    readout.textContent = text;
    drawTimeline();
    root.setAttribute("data-step", String(s));
    root.setAttribute("data-ego", cx.toFixed(2) + "," + cy.toFixed(2));
    root.setAttribute("data-plan", String(plan));
    root.setAttribute("data-layer", String(layer));
    root.setAttribute("data-playing", timer ? "1" : "0");
    root.setAttribute("data-checksum", checksum());
  }
  const TL_LEFT = 96, TL_RIGHT = 8, ROW = 11;
  function tx(s) { return TL_LEFT + (tl.width - TL_LEFT - TL_RIGHT) * (S > 1 ? s / (S - 1) : 0); }
  function drawTimeline() {
    const W = tl.width, H = tl.height, top = 4;
    tctx.clearRect(0, 0, W, H);
    tctx.font = "10px sans-serif";
    const colW = (W - TL_LEFT - TL_RIGHT) / Math.max(S - 1, 1);
    EVENT_ROWS.forEach(function (e, i) {
      const y = top + i * ROW;
      tctx.fillStyle = "#f4f4f6"; tctx.fillRect(TL_LEFT, y, W - TL_LEFT - TL_RIGHT, ROW - 2);
      tctx.fillStyle = "#333"; tctx.fillText(e[1], 4, y + ROW - 3);
      tctx.fillStyle = e[2];
      (D.events[e[0]] || []).forEach(function (iv) {
        const x0 = Math.min(tx(iv[0]), W - TL_RIGHT - 2);
        const x1 = Math.min(Math.max(tx(iv[1]), x0 + Math.max(colW, 2)), W - TL_RIGHT);
        tctx.fillRect(x0, y, x1 - x0, ROW - 2);
      });
    });
    const py = top + EVENT_ROWS.length * ROW;
    tctx.fillStyle = "#333"; tctx.fillText("plans", 4, py + ROW - 3);
    tctx.fillStyle = "#16a34a";
    D.plans.steps.forEach(function (p) { tctx.fillRect(tx(p) - 0.5, py + 2, 1, ROW - 5); });
    const x = tx(step);
    tctx.fillStyle = "#1f6fd1"; tctx.fillRect(x - 1, 0, 2, H);
  }
  function setStep(s, fromUser) {
    step = Math.max(0, Math.min(S - 1, Math.round(Number(s) || 0)));
    scrub.value = String(step);
    draw();
    if (fromUser) {
      try {
        const q = new URLSearchParams(location.search);
        q.set("step", String(step));
        history.replaceState(null, "", "?" + q.toString() + location.hash);
      } catch (err) { /* a browser that refuses to rewrite a file URL keeps the old one */ }
    }
  }
  function stop() {
    if (timer) { clearInterval(timer); timer = null; }
    playBtn.textContent = "play"; root.setAttribute("data-playing", "0");
  }
  function play() {
    if (timer) { stop(); return; }
    if (step >= S - 1) { setStep(0, true); }
    playBtn.textContent = "pause";
    timer = setInterval(function () {
      if (step >= S - 1) { stop(); return; }
      setStep(step + 1, true);
    }, Math.round(D.dt_s * 1000));
    root.setAttribute("data-playing", "1");
  }
  scrub.max = String(S - 1);
  scrub.addEventListener("input", function () { stop(); setStep(scrub.value, true); });
  document.getElementById("prev").addEventListener("click", function () { stop(); setStep(step - 1, true); });
  document.getElementById("next").addEventListener("click", function () { stop(); setStep(step + 1, true); });
  playBtn.addEventListener("click", play);
  ["show-attention", "show-cost"].forEach(function (id) {
    const el = document.getElementById(id);
    if (el) { el.addEventListener("change", draw); }
  });
  function seek(ev) {
    const r = tl.getBoundingClientRect();
    const f = (ev.clientX - r.left) * tl.width / r.width;
    stop(); setStep((f - TL_LEFT) / (tl.width - TL_LEFT - TL_RIGHT) * (S - 1), true);
  }
  tl.addEventListener("click", seek);
  document.addEventListener("keydown", function (ev) {
    const t = ev.target;
    if (t === scrub || (t && (t.tagName === "SELECT" || t.tagName === "TEXTAREA" || (t.tagName === "INPUT" && t.type !== "checkbox")))) { return; }
    const by = ev.shiftKey ? 10 : 1;
    if (ev.key === "ArrowRight") { stop(); setStep(step + by, true); }
    else if (ev.key === "ArrowLeft") { stop(); setStep(step - by, true); }
    else if (ev.key === "Home") { stop(); setStep(0, true); }
    else if (ev.key === "End") { stop(); setStep(S - 1, true); }
    else if (ev.key === " ") { play(); }
    else { return; }
    ev.preventDefault();
  });
  if (layers) {
    ["attention", "cost"].forEach(function (kind) {
      (layers[kind] || []).forEach(function (url, i) {
        const img = new Image();
        img.onload = function () { if (lastAtOrBefore(layers.steps, step) === i) { draw(); } };
        img.src = url;
        layerImages[kind][i] = img;
      });
    });
  }
  const q = new URLSearchParams(location.search);
  setStep(q.has("step") ? q.get("step") : 0, false);
  root.setAttribute("data-viewer-ready", "1");
})();
"""
