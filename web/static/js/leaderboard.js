/* Leaderboard page: benchmark/camera/split selection, server + client sorting, CI display, downloads. */
"use strict";
(() => {
  const { el, api, pct, date, safeUrl, PAPER_METRICS } = SB;
  const q = new URLSearchParams(location.search);
  const state = {
    benchmark: "", camera: q.get("camera") || "realsense", split: q.get("split") || "all",
    sort: q.get("sort") || "AP", order: q.get("order") || "desc", rows: [],
  };
  const $ = (id) => document.getElementById(id);
  const status = (msg, isError) => { $("lb-status").textContent = msg; $("lb-status").classList.toggle("error", !!isError); };

  /** {value, ci} of metric `name` for `split` in a leaderboard row (tolerates flat and nested layouts). */
  function cell(row, split, name) {
    const keys = split === "all" ? ["all", "overall"] : [split];
    const containers = [];
    for (const k of keys) {
      if (row.splits && row.splits[k]) containers.push(row.splits[k]);
      if (row.results && row.results[k]) containers.push(row.results[k]);
      if (row[k] && typeof row[k] === "object") containers.push(row[k]);
    }
    containers.push(row);
    for (const c of containers) {
      let v = c.metrics && c.metrics[name] !== undefined ? c.metrics[name] : c[name];
      if (v === undefined || v === null) continue;
      let ci = (c.ci && c.ci[name]) || c[name + "_ci"] || null;
      if (typeof v === "object") { ci = v.ci || ci; v = v.value !== undefined ? v.value : v.mean; }
      return { value: typeof v === "number" ? v : Number(v), ci: Array.isArray(ci) ? ci : null };
    }
    return { value: NaN, ci: null };
  }

  function sortKey(row) {
    if (state.sort === "rank") return row.rank || 0;
    if (state.sort === "submitted_at") return Date.parse(row.submitted_at) || 0;
    const v = cell(row, state.split, state.sort).value;
    return isFinite(v) ? v : -Infinity;
  }
  function sortedRows() {
    const dir = state.order === "asc" ? 1 : -1;
    return state.rows.map((r, i) => [r, i]).sort((a, b) => {
      const ka = sortKey(a[0]), kb = sortKey(b[0]);
      return ka === kb ? a[1] - b[1] : (ka < kb ? -dir : dir);
    }).map((x) => x[0]);
  }

  function queryString(extra) {
    const p = new URLSearchParams({ camera: state.camera, split: state.split });
    if (PAPER_METRICS.includes(state.sort) || state.sort === "submitted_at") { p.set("sort", state.sort); p.set("order", state.order); }
    for (const [k, v] of Object.entries(extra || {})) p.set(k, v);
    return p.toString();
  }
  function updateChrome() {
    for (const b of document.querySelectorAll("#lb-cameras button"))
      b.setAttribute("aria-pressed", String(b.dataset.camera === state.camera));
    for (const b of document.querySelectorAll("#lb-splits button")) {
      const on = b.dataset.split === state.split;
      b.setAttribute("aria-selected", String(on)); b.tabIndex = on ? 0 : -1;
    }
    for (const th of document.querySelectorAll("#leaderboard thead th")) {
      const btn = th.querySelector("button.sort");
      if (btn && btn.dataset.sort === state.sort) th.setAttribute("aria-sort", state.order === "asc" ? "ascending" : "descending");
      else th.removeAttribute("aria-sort");
    }
    const base = `${SB.API}/leaderboards/${encodeURIComponent(state.benchmark)}?`;
    $("lb-csv").href = base + queryString({ format: "csv" });
    $("lb-json").href = base + queryString({ format: "json" });
    $("lb-benchmark-name").textContent = state.benchmark;
    const url = `/leaderboard/${encodeURIComponent(state.benchmark)}?` +
      new URLSearchParams({ camera: state.camera, split: state.split, sort: state.sort, order: state.order });
    history.replaceState(null, "", url);
  }

  function methodCell(row) {
    const paper = safeUrl(row.paper_url), code = safeUrl(row.code_url);
    const name = row.method_name || `submission ${row.submission_id}`;
    const main = paper ? el("a", { class: "method-name", href: paper, rel: "noopener", target: "_blank", title: "paper" }, name)
      : el("span", { class: "method-name" }, name);
    return el("td", { class: "method" },
      row.is_baseline ? el("span", { class: "baseline-mark", title: "baseline", "aria-label": "baseline" }, "★ ") : null,
      main,
      code ? el("a", { class: "links", href: code, rel: "noopener", target: "_blank" }, "[code]") : null,
      row.submission_id !== undefined ? el("a", { class: "links", href: `/submissions/${row.submission_id}` }, "[details]") : null,
      el("span", { class: "owner" }, row.owner ? `by ${typeof row.owner === "object" ? row.owner.name : row.owner}` : ""));
  }
  function render() {
    updateChrome();
    const body = document.querySelector("#leaderboard tbody");
    const rows = sortedRows();
    body.replaceChildren(...rows.map((row, i) => {
      const tr = el("tr", { class: row.is_baseline ? "baseline" : "", dataset: { submission: row.submission_id } },
        el("td", { class: "rank" }, String(row.rank !== undefined ? row.rank : i + 1)), methodCell(row));
      for (const name of PAPER_METRICS) {
        const c = cell(row, state.split, name);
        tr.append(el("td", { class: "num", dataset: { metric: name, value: c.value } }, pct(c.value),
          c.ci ? el("span", { class: "ci", title: "95% bootstrap CI" }, `[${pct(c.ci[0])}, ${pct(c.ci[1])}]`) : null));
      }
      tr.append(el("td", {}, date(row.submitted_at)), el("td", {}, el("code", {}, row.evaluator_version || "–")));
      return tr;
    }));
    if (!rows.length) body.append(el("tr", {}, el("td", { colspan: 10, class: "muted" }, "No finished public submissions yet.")));
  }

  async function load() {
    if (!state.benchmark) return;
    status("Loading…");
    try {
      const body = await api(`/leaderboards/${encodeURIComponent(state.benchmark)}?${queryString({ format: "json" })}`);
      state.rows = SB.listOf(body, "rows", "entries");
      render();
      status(`${state.rows.length} method${state.rows.length === 1 ? "" : "s"} · ${state.camera} · ${state.split === "all" ? "all test scenes" : state.split}`);
    } catch (e) {
      state.rows = []; render();
      status(`Could not load the leaderboard: ${e.message}`, true);
    }
  }

  function applyBenchmark(b) {
    state.benchmark = b.name;
    const cams = Array.isArray(b.cameras) && b.cameras.length ? b.cameras : ["realsense", "kinect"];
    for (const btn of document.querySelectorAll("#lb-cameras button")) btn.disabled = !cams.includes(btn.dataset.camera);
    if (!cams.includes(state.camera)) state.camera = cams[0];
  }

  async function init() {
    const select = $("lb-benchmark");
    const initial = select.dataset.initial || decodeURIComponent((location.pathname.split("/leaderboard/")[1] || ""));
    let list = [];
    try { list = await SB.fillBenchmarkSelect(select, initial); } catch (e) { status(`Could not list benchmarks: ${e.message}`, true); }
    // the demo's set-up (setup.js): a benchmark registered meanwhile reloads the page, new baseline
    // results reload the rows
    window.addEventListener("suctionboard:setup", async () => {
      if (list.length) { load(); return; }
      try { if ((await SB.benchmarks()).length) location.reload(); } catch (e) { /* next poll */ }
    });
    if (!list.length) { if (!$("lb-status").textContent) status("No benchmark registered yet."); render(); return; }
    applyBenchmark(list.find((b) => b.name === select.value) || list[0]);
    select.addEventListener("change", () => { applyBenchmark(list.find((b) => b.name === select.value)); load(); });
    for (const btn of document.querySelectorAll("#lb-cameras button"))
      btn.addEventListener("click", () => { state.camera = btn.dataset.camera; load(); });
    const tabs = [...document.querySelectorAll("#lb-splits button")];
    tabs.forEach((btn, i) => {
      btn.addEventListener("click", () => { state.split = btn.dataset.split; render(); load(); });
      btn.addEventListener("keydown", (ev) => {
        const d = ev.key === "ArrowRight" ? 1 : ev.key === "ArrowLeft" ? -1 : 0;
        if (d) { const t = tabs[(i + d + tabs.length) % tabs.length]; t.focus(); t.click(); }
      });
    });
    for (const btn of document.querySelectorAll("#leaderboard button.sort"))
      btn.addEventListener("click", () => {
        const col = btn.dataset.sort;
        if (state.sort === col) state.order = state.order === "desc" ? "asc" : "desc";
        else { state.sort = col; state.order = col === "rank" ? "asc" : "desc"; }
        render(); load();
      });
    await load();
  }
  init();
})();
