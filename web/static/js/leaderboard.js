/* Leaderboard page: benchmark/camera/split selection, sorting (by the server), CI display, downloads.
   A row is one fixed submission chosen by the server (its owner's pin, else its best AP on "all");
   the page only asks for an order and shows the server's rows and ranks as they come. */
"use strict";
(() => {
  // the columns (paper metrics) and splits are window.SB's facts (web/constants.py); the sort
  // fields are this page's (web/routes.py renders them into #lb-config)
  const { el, api, pct, date, safeUrl, paperMetrics, resultSplits, allSplit } = SB;
  const CONFIG = JSON.parse(document.getElementById("lb-config").textContent);
  const q = new URLSearchParams(location.search);
  const wanted = (value, allowed, fallback) => (allowed.includes(value) ? value : fallback);
  const state = {
    benchmark: "", camera: q.get("camera") || "realsense", split: wanted(q.get("split"), resultSplits, allSplit),
    sort: wanted(q.get("sort"), CONFIG.sorts, "AP"), order: q.get("order") === "asc" ? "asc" : "desc", rows: [],
  };
  const $ = (id) => document.getElementById(id);
  const status = (msg, isError) => { $("lb-status").textContent = msg; $("lb-status").classList.toggle("error", !!isError); };

  /** {value, ci} of metric `name` for `split` in a leaderboard row (null value: none). */
  function cell(row, split, name) {
    const c = (row.splits[split] || {})[name];
    return c ? { value: c.value, ci: c.ci } : { value: null, ci: null };
  }

  function queryString(extra) {
    const p = new URLSearchParams({ camera: state.camera, split: state.split, sort: state.sort, order: state.order });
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
      el("a", { class: "links", href: `/submissions/${row.submission_id}` }, "[details]"),
      row.pinned ? [" ", el("span", { class: "badge pin-mark", title: "its owner pinned this submission as the method's row" }, "pinned")] : null,
      el("span", { class: "owner" }, `by ${row.owner}`));
  }
  function render() {
    updateChrome();
    const body = document.querySelector("#leaderboard tbody");
    const rows = state.rows;  // in the server's order, with the server's (shared) ranks
    body.replaceChildren(...rows.map((row) => {
      const tr = el("tr", { class: row.is_baseline ? "baseline" : "", dataset: { submission: row.submission_id } },
        el("td", { class: "rank" }, String(row.rank)), methodCell(row));
      for (const name of paperMetrics) {
        const c = cell(row, state.split, name);
        tr.append(el("td", { class: "num", dataset: { metric: name, value: c.value === null ? "" : c.value } }, pct(c.value),
          c.ci ? el("span", { class: "ci", title: "95% bootstrap CI" }, `[${pct(c.ci[0])}, ${pct(c.ci[1])}]`) : null));
      }
      tr.append(el("td", {}, date(row.submitted_at)), el("td", {}, el("code", {}, row.evaluator_version || "–")));
      return tr;
    }));
    if (!rows.length) body.append(el("tr", {}, el("td", { colspan: paperMetrics.length + 4, class: "muted" }, "No finished public submissions yet.")));
  }

  let latest = 0;  // only the answer to the latest request is shown (clicks may overtake each other)
  /** Fetch the rows for the current state and show them; the headers' aria-sort follows what is shown. */
  async function load() {
    if (!state.benchmark) return;
    const mine = ++latest;
    status("Loading…");
    try {
      const body = await api(`/leaderboards/${encodeURIComponent(state.benchmark)}?${queryString({ format: "json" })}`);
      if (mine !== latest) return;
      state.rows = body.rows;
      render();
      status(`${state.rows.length} method${state.rows.length === 1 ? "" : "s"} · ${state.camera} · ${state.split === allSplit ? "all test scenes" : state.split}`);
    } catch (e) {
      if (mine !== latest) return;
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
      btn.addEventListener("click", () => { state.split = btn.dataset.split; load(); });
      btn.addEventListener("keydown", (ev) => {
        const d = ev.key === "ArrowRight" ? 1 : ev.key === "ArrowLeft" ? -1 : 0;
        if (d) { const t = tabs[(i + d + tabs.length) % tabs.length]; t.focus(); t.click(); }
      });
    });
    for (const btn of document.querySelectorAll("#leaderboard button.sort"))
      btn.addEventListener("click", () => {
        const col = btn.dataset.sort;
        if (state.sort === col) state.order = state.order === "desc" ? "asc" : "desc";
        else { state.sort = col; state.order = col === "method_name" ? "asc" : "desc"; }
        load();
      });
    await load();
  }
  init();
})();
