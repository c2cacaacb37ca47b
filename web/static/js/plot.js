/* Small dependency-free SVG plots: line charts and bar charts with axes, ticks and legends. */
"use strict";
const SBPlot = (() => {
  const NS = "http://www.w3.org/2000/svg";
  const COLORS = ["#1f77b4", "#2ca02c", "#ff7f0e", "#d62728", "#9467bd", "#8c564b"];
  function s(tag, attrs, text) {
    const n = document.createElementNS(NS, tag);
    for (const [k, v] of Object.entries(attrs || {})) n.setAttribute(k, v);
    if (text !== undefined) n.textContent = text;
    return n;
  }
  function niceMax(v) {
    if (!(v > 0)) return 1;
    const p = Math.pow(10, Math.floor(Math.log10(v)));
    for (const m of [1, 2, 2.5, 5, 10]) if (m * p >= v) return m * p;
    return 10 * p;
  }
  function frame(opts, W, H) {
    const m = { l: 48, r: 12, t: 10, b: 40 };
    const svg = s("svg", { viewBox: `0 0 ${W} ${H}`, role: "img", "aria-label": opts.title || "plot",
      "data-kind": opts.kind });
    svg.append(s("title", {}, opts.title || ""));
    return { svg, m, iw: W - m.l - m.r, ih: H - m.t - m.b };
  }
  function yAxis(g, f, yMax, fmt, label) {
    const axis = s("g", { class: "axis" }), grid = s("g", { class: "grid" });
    for (let i = 0; i <= 5; i++) {
      const v = (yMax * i) / 5, y = f.m.t + f.ih - (f.ih * i) / 5;
      grid.append(s("line", { x1: f.m.l, x2: f.m.l + f.iw, y1: y, y2: y }));
      axis.append(s("text", { x: f.m.l - 6, y: y + 4, "text-anchor": "end" }, fmt(v)));
    }
    axis.append(s("line", { x1: f.m.l, x2: f.m.l, y1: f.m.t, y2: f.m.t + f.ih }));
    axis.append(s("line", { x1: f.m.l, x2: f.m.l + f.iw, y1: f.m.t + f.ih, y2: f.m.t + f.ih }));
    if (label) axis.append(s("text", { x: 12, y: f.m.t + f.ih / 2, transform: `rotate(-90 12 ${f.m.t + f.ih / 2})`,
      "text-anchor": "middle" }, label));
    g.append(grid, axis);
  }
  function legend(svg, f, names, colors) {
    const g = s("g", { class: "legend" });
    let x = f.m.l + 8;
    names.forEach((name, i) => {
      g.append(s("rect", { x, y: f.m.t + 4, width: 10, height: 10, fill: colors[i] }));
      g.append(s("text", { x: x + 14, y: f.m.t + 13 }, name));
      x += 22 + 7 * name.length;
    });
    svg.append(g);
  }
  const pctFmt = (v) => (100 * v).toFixed(0) + "%";

  /** Line chart. opts: {x: [..], series: [{name, values}], xLabel, yLabel, yMax, title}. */
  function lines(container, opts) {
    const W = 420, H = 260, f = frame(Object.assign({ kind: "lines" }, opts), W, H);
    const xs = opts.x, n = xs.length;
    const all = opts.series.flatMap((se) => se.values.filter((v) => isFinite(v)));
    const yMax = opts.yMax || niceMax(Math.max(0, ...all));
    const xMin = xs[0], xMax = xs[n - 1] === xMin ? xMin + 1 : xs[n - 1];
    const px = (x) => f.m.l + ((x - xMin) / (xMax - xMin)) * f.iw;
    const py = (y) => f.m.t + f.ih - (Math.min(y, yMax) / yMax) * f.ih;
    yAxis(f.svg, f, yMax, opts.yFmt || pctFmt, opts.yLabel);
    const ax = s("g", { class: "axis" });
    const ticks = opts.xTicks || xs.filter((_, i) => i % Math.max(1, Math.round(n / 6)) === 0 || i === n - 1);
    for (const t of ticks) ax.append(s("text", { x: px(t), y: f.m.t + f.ih + 15, "text-anchor": "middle" }, String(t)));
    if (opts.xLabel) ax.append(s("text", { x: f.m.l + f.iw / 2, y: H - 6, "text-anchor": "middle" }, opts.xLabel));
    f.svg.append(ax);
    const colors = opts.series.map((se, i) => se.color || COLORS[i % COLORS.length]);
    let points = 0;
    opts.series.forEach((se, i) => {
      const pts = se.values.map((v, j) => (isFinite(v) ? [px(xs[j]), py(v)] : null)).filter(Boolean);
      points += pts.length;
      const d = pts.map((p, j) => (j ? "L" : "M") + p[0].toFixed(1) + " " + p[1].toFixed(1)).join(" ");
      const path = s("path", { d, fill: "none", stroke: colors[i], "stroke-width": 2, class: "series",
        "data-name": se.name, "data-n": pts.length });
      path.append(s("title", {}, se.name));
      f.svg.append(path);
      if (opts.markers) for (const p of pts) f.svg.append(s("circle", { cx: p[0], cy: p[1], r: 3, fill: colors[i] }));
    });
    legend(f.svg, f, opts.series.map((se) => se.name), colors);
    f.svg.setAttribute("data-series", opts.series.length);
    f.svg.setAttribute("data-points", points);
    container.replaceChildren(f.svg);
    return f.svg;
  }

  /** Vertical bar chart. opts: {labels, values, colors?, yLabel, yMax, yFmt, valueFmt, title, series?}. */
  function bars(container, opts) {
    const n = opts.labels.length;
    const W = opts.width || Math.max(420, Math.min(1100, 40 + n * 26)), H = (opts.height || 260) + (opts.rotate ? 20 : 0);
    const f = frame(Object.assign({ kind: "bars" }, opts), W, H);
    f.m.b = opts.rotate ? 72 : 40; f.ih = H - f.m.t - f.m.b;
    const yMax = opts.yMax || niceMax(Math.max(0, ...opts.values.filter((v) => isFinite(v))));
    yAxis(f.svg, f, yMax, opts.yFmt || pctFmt, opts.yLabel);
    const bw = f.iw / Math.max(1, n);
    const ax = s("g", { class: "axis" });
    opts.labels.forEach((label, i) => {
      const v = isFinite(opts.values[i]) ? opts.values[i] : 0;
      const h = (Math.min(v, yMax) / yMax) * f.ih, x = f.m.l + i * bw + bw * 0.15;
      const rect = s("rect", { x, y: f.m.t + f.ih - h, width: bw * 0.7, height: Math.max(h, 0), class: "bar",
        fill: (opts.colors && opts.colors[i]) || COLORS[0], "data-label": label, "data-value": v });
      rect.append(s("title", {}, `${label}: ${(opts.valueFmt || ((x) => (100 * x).toFixed(2) + "%"))(v)}`));
      f.svg.append(rect);
      const tx = x + bw * 0.35, ty = f.m.t + f.ih + 14;
      ax.append(s("text", opts.rotate ? { x: tx + 4, y: ty, "text-anchor": "end", transform: `rotate(-35 ${tx + 4} ${ty})` }
        : { x: tx, y: ty, "text-anchor": "middle" }, label));
    });
    f.svg.append(ax);
    f.svg.setAttribute("data-points", n);
    container.replaceChildren(f.svg);
    return f.svg;
  }
  return { lines, bars, COLORS };
})();
