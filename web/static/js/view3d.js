/* 3-D view: a small canvas point renderer (z-buffered points + suction cups), mouse/keyboard rotation. */
"use strict";
(() => {
  const { el } = SB;
  const $ = (id) => document.getElementById(id);
  const canvas = $("v3-canvas"), ctx = canvas.getContext("2d");
  const OUTCOME_COLORS = { success: "#2ca02c", below_threshold: "#bcbd22", wrench_failed: "#9467bd",
    seal_failed: "#ff7f0e", collided: "#d62728" };
  const view = { yaw: 0, pitch: 0, zoom: 1, data: null, center: [0, 0, 0], radius: 1, dist: 1 };
  const status = (msg, isError) => { $("v3-status").textContent = msg; $("v3-status").classList.toggle("error", !!isError); };

  function scoreColor(t) { // 0..1 -> blue..red
    const x = Math.max(0, Math.min(1, t));
    return `rgb(${Math.round(40 + 215 * x)},${Math.round(90 + 80 * (1 - Math.abs(2 * x - 1)))},${Math.round(230 * (1 - x) + 20)})`;
  }
  function rotation() {
    const cy = Math.cos(view.yaw), sy = Math.sin(view.yaw), cp = Math.cos(view.pitch), sp = Math.sin(view.pitch);
    // R = Rx(pitch) * Ry(yaw), camera frame (x right, y down, z forward)
    return [[cy, 0, sy], [sp * sy, cp, -sp * cy], [-cp * sy, sp, cp * cy]];
  }
  function projector() {
    const R = rotation(), W = canvas.width, H = canvas.height, c = view.center;
    const dist = view.dist / view.zoom, F = (0.45 * Math.min(W, H) * view.dist) / view.radius;
    return (x, y, z) => {
      const a = x - c[0], b = y - c[1], d = z - c[2];
      const qx = R[0][0] * a + R[0][1] * b + R[0][2] * d;
      const qy = R[1][0] * a + R[1][1] * b + R[1][2] * d;
      const qz = R[2][0] * a + R[2][1] * b + R[2][2] * d + dist;
      if (qz <= 1e-3) return null;
      return [W / 2 + (F * qx) / qz, H / 2 + (F * qy) / qz, qz];
    };
  }
  function draw() {
    const W = canvas.width, H = canvas.height;
    ctx.fillStyle = "#0f1522"; ctx.fillRect(0, 0, W, H);
    const data = view.data;
    if (!data) return;
    const proj = projector();
    const img = ctx.getImageData(0, 0, W, H), px = new Uint32Array(img.data.buffer);
    const zbuf = new Float32Array(W * H).fill(Infinity);
    const P = data.points, C = data.colors, n = P.length / 3;
    let drawn = 0;
    const size = Math.max(2, Math.round((W / 520) * Math.sqrt(view.zoom)));
    for (let i = 0; i < n; i++) {
      const q = proj(P[3 * i], P[3 * i + 1], P[3 * i + 2]);
      if (!q) continue;
      const u = q[0] | 0, v = q[1] | 0;
      if (u < 0 || v < 0 || u >= W - size || v >= H - size) continue;
      const col = (255 << 24) | (C[3 * i + 2] << 16) | (C[3 * i + 1] << 8) | C[3 * i];
      for (let dv = 0; dv < size; dv++) for (let du = 0; du < size; du++) {
        const k = (v + dv) * W + u + du;
        if (q[2] < zbuf[k]) { zbuf[k] = q[2]; px[k] = col; }
      }
      drawn++;
    }
    ctx.putImageData(img, 0, 0);
    const byOutcome = $("v3-color").value === "outcome" && data.outcomes;
    const scores = data.suctions.map((s) => s.score);
    const lo = Math.min(...scores), hi = Math.max(...scores);
    const cups = data.suctions.map((s) => ({ s, depth: (proj(...s.point) || [0, 0, 0])[2] })).sort((a, b) => b.depth - a.depth);
    for (const { s } of cups) {
      const color = byOutcome ? OUTCOME_COLORS[s.outcome] || "#ccc" : scoreColor(hi > lo ? (s.score - lo) / (hi - lo) : 1);
      drawCup(proj, s.point, s.direction, color);
    }
    canvas.dataset.points = String(drawn);
    canvas.dataset.suctions = String(data.suctions.length);
    canvas.dataset.yaw = view.yaw.toFixed(3);
    canvas.dataset.pitch = view.pitch.toFixed(3);
    canvas.dataset.zoom = view.zoom.toFixed(3);
  }
  function drawCup(proj, p, d, color) {
    // ring of radius 1 cm around p, perpendicular to d, and a 3 cm stem along d (towards the cup's approach side)
    let a = Math.abs(d[0]) < 0.9 ? [1, 0, 0] : [0, 1, 0];
    const cross = (x, y) => [x[1] * y[2] - x[2] * y[1], x[2] * y[0] - x[0] * y[2], x[0] * y[1] - x[1] * y[0]];
    const norm = (x) => { const l = Math.hypot(...x) || 1; return x.map((v) => v / l); };
    const e1 = norm(cross(d, a)), e2 = norm(cross(d, e1)), r = 0.01;
    const ring = [];
    for (let i = 0; i <= 16; i++) {
      const t = (2 * Math.PI * i) / 16, c = Math.cos(t) * r, s = Math.sin(t) * r;
      ring.push(proj(p[0] + c * e1[0] + s * e2[0], p[1] + c * e1[1] + s * e2[1], p[2] + c * e1[2] + s * e2[2]));
    }
    const top = proj(p[0] + 0.03 * d[0], p[1] + 0.03 * d[1], p[2] + 0.03 * d[2]), base = proj(...p);
    if (ring.some((q) => !q) || !top || !base) return;
    ctx.strokeStyle = color; ctx.lineWidth = 2; ctx.beginPath();
    ring.forEach((q, i) => (i ? ctx.lineTo(q[0], q[1]) : ctx.moveTo(q[0], q[1])));
    ctx.moveTo(base[0], base[1]); ctx.lineTo(top[0], top[1]); ctx.stroke();
  }
  function legend() {
    const data = view.data, node = $("v3-legend");
    if (!data || !data.suctions.length) { node.replaceChildren(el("span", {}, "no suctions")); return; }
    if ($("v3-color").value === "outcome" && data.outcomes)
      node.replaceChildren(...Object.entries(OUTCOME_COLORS).map(([k, c]) =>
        el("div", {}, el("span", { class: "sw", style: `background:${c}` }), k.replace("_", " "))));
    else node.replaceChildren(el("div", {}, el("span", { class: "sw", style: `background:${scoreColor(0)}` }), "low score"),
      el("div", {}, el("span", { class: "sw", style: `background:${scoreColor(1)}` }), "high score"));
  }
  function table() {
    const rows = view.data ? view.data.suctions : [];
    const f3 = (x) => (typeof x === "number" ? x.toFixed(3) : "–");
    document.querySelector("#v3-table tbody").replaceChildren(...rows.map((s) => el("tr", { dataset: { outcome: s.outcome || "" } },
      el("td", {}, String(s.rank)), el("td", { class: "num" }, f3(s.score)),
      el("td", {}, s.outcome ? el("span", {}, el("span", { class: "sw", style: `background:${OUTCOME_COLORS[s.outcome]}` }), " ", s.outcome.replace("_", " ")) : "–"),
      el("td", { class: "num" }, f3(s.seal)), el("td", { class: "num" }, f3(s.wrench)),
      el("td", {}, el("code", {}, s.point.map((v) => v.toFixed(3)).join(", "))))));
  }
  function fit() {
    // centre on the suctions (the objects) when there are any, else on the cloud; radius = 85th
    // percentile of the distances so a large table does not shrink the objects to a few pixels
    const P = view.data.points, n = P.length / 3, S = view.data.suctions;
    if (!n) { view.center = [0, 0, 0.5]; view.radius = 0.3; view.dist = 0.5; return; }
    const c = [0, 0, 0];
    if (S.length) for (const s of S) for (let j = 0; j < 3; j++) c[j] += s.point[j] / S.length;
    else for (let i = 0; i < n; i++) for (let j = 0; j < 3; j++) c[j] += P[3 * i + j] / n;
    const d = new Float64Array(n);
    for (let i = 0; i < n; i++) d[i] = Math.hypot(P[3 * i] - c[0], P[3 * i + 1] - c[1], P[3 * i + 2] - c[2]);
    d.sort();
    view.center = c; view.radius = Math.max(d[Math.floor(0.85 * (n - 1))], 0.05);
    view.dist = Math.max(Math.hypot(...c), 2 * view.radius);
  }
  function reset() { view.yaw = 0; view.pitch = 0; view.zoom = 1; draw(); }

  // outcomes come from the worker's cache: while it computes them ("pending"), ask again shortly
  let pendingTimer = null, pendingTries = 0;
  async function load(auto) {
    clearTimeout(pendingTimer);
    if (auto !== true) pendingTries = 0;
    const bm = $("v3-benchmark").value, scene = $("v3-scene").value, cam = $("v3-camera").value, v = $("v3-view").value;
    const sub = $("v3-submission").value.trim();
    const params = new URLSearchParams({ benchmark: bm, scene, camera: cam, view: v, color: $("v3-color").value });
    if (sub) params.set("submission", sub);
    history.replaceState(null, "", `/view3d?${params}`);
    if (!bm) { status("No benchmark registered.", true); return; }
    status("Loading…");
    try {
      const q = sub ? `?submission=${encodeURIComponent(sub)}` : "";
      const data = await SB.request(`/web/api/view3d/${encodeURIComponent(bm)}/${scene}/${cam}/${v}${q}`);
      view.data = data; fit(); reset(); legend(); table();
      status(`Scene ${data.scene_id} (${data.split}) · ${data.camera} · view ${data.view} · ${data.n_points} points · ` +
        `${data.suctions.length} suctions${data.source && data.suctions.length ? " from " + data.source : ""}` +
        (data.suctions.length && !data.outcomes ? " (outcomes not available)" : "") + (data.note ? ` · ${data.note}` : ""));
      if (data.pending && pendingTries < 40) { pendingTries++; pendingTimer = setTimeout(() => load(true), 1500); }
    } catch (e) {
      view.data = null; draw(); legend(); table();
      status(`Could not load the view: ${e.message}`, true);
    }
  }

  function resize() {
    const w = Math.round(canvas.clientWidth || 800);
    if (w !== canvas.width) { canvas.width = w; canvas.height = Math.round(w * 0.7); draw(); }
  }
  window.addEventListener("resize", resize);
  resize();

  let drag = null;
  canvas.addEventListener("pointerdown", (e) => { drag = [e.clientX, e.clientY]; canvas.setPointerCapture(e.pointerId); });
  canvas.addEventListener("pointermove", (e) => {
    if (!drag) return;
    view.yaw += (e.clientX - drag[0]) * 0.01; view.pitch += (e.clientY - drag[1]) * 0.01; drag = [e.clientX, e.clientY]; draw();
  });
  canvas.addEventListener("pointerup", () => { drag = null; });
  canvas.addEventListener("wheel", (e) => { e.preventDefault(); view.zoom *= e.deltaY < 0 ? 1.1 : 1 / 1.1; draw(); }, { passive: false });
  canvas.addEventListener("keydown", (e) => {
    const step = 0.1, keys = { ArrowLeft: () => (view.yaw -= step), ArrowRight: () => (view.yaw += step),
      ArrowUp: () => (view.pitch -= step), ArrowDown: () => (view.pitch += step),
      "+": () => (view.zoom *= 1.1), "=": () => (view.zoom *= 1.1), "-": () => (view.zoom /= 1.1), "0": reset };
    if (keys[e.key]) { e.preventDefault(); keys[e.key](); draw(); }
  });
  $("v3-color").addEventListener("change", () => { draw(); legend(); });
  $("v3-form").addEventListener("submit", (e) => { e.preventDefault(); load(); });

  const q = new URLSearchParams(location.search);
  for (const [k, id] of [["scene", "v3-scene"], ["camera", "v3-camera"], ["view", "v3-view"], ["submission", "v3-submission"], ["color", "v3-color"]])
    if (q.get(k)) $(id).value = q.get(k);
  SB.fillBenchmarkSelect($("v3-benchmark"), q.get("benchmark")).then((list) => {
    draw();
    if (list.length && q.get("benchmark")) load();
    else if (!list.length) status("No benchmark registered.", true);
    else status("Choose a scene and view, then press Show.");
  }).catch((e) => status(`Could not list benchmarks: ${e.message}`, true));
})();
