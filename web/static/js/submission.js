/* Submission page: live status/progress polling, validation report, per-split results and plots. */
"use strict";
(() => {
  // facts from Python (web/constants.py); results in the one layout of evaluator.results.Results
  const { el, api, pct, dateTime, isNum, safeUrl, thresholds, terminal, paperMetrics, topK, allSplit, testSplits,
    failures: FAILURES } = SB;
  const $ = (id) => document.getElementById(id);
  const id = $("status-card").dataset.submission;
  const POLL_MS = 1000;
  // FAILURES ([name, label], worst first) come from Python; their colours are this page's
  const FAIL_COLORS = { collided: "#d62728", seal_failed: "#ff7f0e", wrench_failed: "#9467bd",
    below_threshold: "#8c8c8c", success: "#2ca02c", missing: "#c7c7c7" };
  const SPLIT_COLORS = { test_seen: "#1f77b4", test_similar: "#2ca02c", test_novel: "#ff7f0e" };
  let selectedSplit = null, last = null, timer = null;

  function renderStatus(sub) {
    const badge = $("sub-status");
    badge.textContent = sub.status; badge.dataset.status = sub.status;
    $("sub-reason").textContent = sub.status_reason || "";
    // the API tells owners/admins apart only by answering; show the button to anyone holding a token
    $("sub-cancel").hidden = terminal.includes(sub.status) || !SB.signedIn();
    const pr = sub.progress || {};
    const done = isNum(pr.done) ? pr.done : 0, total = isNum(pr.total) && pr.total > 0 ? pr.total : 0;
    const bar = $("sub-progress");
    bar.max = total || 1; bar.value = sub.status === "finished" && !total ? 1 : done;
    $("sub-progress-text").textContent = `${done} / ${total || "?"} scenes`;
    $("sub-method").textContent = sub.method_name ? `· ${sub.method_name}` : "";
    const facts = [
      ["Benchmark", sub.benchmark && typeof sub.benchmark === "object" ? sub.benchmark.name : sub.benchmark],
      ["Camera", sub.camera], ["Owner", sub.owner && typeof sub.owner === "object" ? sub.owner.name : sub.owner],
      ["Description", sub.description], ["Paper", sub.paper_url], ["Code", sub.code_url],
      ["Submitted", sub.submitted_at && dateTime(sub.submitted_at)], ["Finished", sub.finished_at && dateTime(sub.finished_at)],
      ["Evaluator", sub.evaluator_version && `${sub.evaluator_version} (${sub.protocol_id || "?"})`],
      ["Ground truth", sub.gt_sha256], ["Archive SHA-256", sub.sha256],
      ["Reused from", sub.reused_from ? (typeof sub.reused_from === "object" ? sub.reused_from.id : sub.reused_from) : null],
    ].filter((f) => f[1] !== null && f[1] !== undefined && f[1] !== "");
    $("sub-facts").replaceChildren(...facts.flatMap(([k, v]) => {
      const url = safeUrl(v);
      return [el("dt", {}, k), el("dd", {}, url ? el("a", { href: url, rel: "noopener" }, url)
        : k === "Reused from" ? el("a", { href: `/submissions/${v}` }, `submission ${v}`) : String(v))];
    }));
    const events = Array.isArray(sub.events) ? sub.events : [];
    $("sub-events").replaceChildren(...events.map((e) =>
      el("li", {}, `${dateTime(e.at)}: ${e.from_status || "–"} → ${e.to_status}${e.reason ? " (" + e.reason + ")" : ""}`)));
  }

  function renderValidation(report) {
    const card = $("validation-card");
    if (!report || (report.ok && !(report.warnings || []).length)) { card.hidden = true; return; }
    card.hidden = false;
    const block = (f, kind) => el("div", { class: `finding ${kind}`, dataset: { code: f.code } },
      el("strong", {}, `${kind === "warning" ? "Warning" : "Error"} ${f.code || ""}`), ": ", f.message || "",
      isNum(f.count) ? ` (${f.count} ${f.count === 1 ? "case" : "cases"})` : "",
      Array.isArray(f.files) && f.files.length ? el("ul", {}, f.files.slice(0, 20).map((x) => el("li", {}, el("code", {}, x))),
        f.files.length > 20 ? el("li", {}, `… and ${f.files.length - 20} more`) : null) : null);
    const counts = report.counts && typeof report.counts === "object"
      ? el("p", { class: "hint" }, Object.entries(report.counts).map(([k, v]) => `${k}: ${v}`).join(" · ")) : null;
    $("validation-body").replaceChildren(
      el("p", {}, report.ok ? "Valid, with warnings." : "The archive was rejected:"),
      ...(report.errors || []).map((f) => block(f, "error")), ...(report.warnings || []).map((f) => block(f, "warning")), counts);
  }

  function splitOrder(keys) {
    const pref = [allSplit, ...testSplits];
    return keys.slice().sort((a, b) => (pref.indexOf(a) + 99 * (pref.indexOf(a) < 0)) - (pref.indexOf(b) + 99 * (pref.indexOf(b) < 0)));
  }
  const splitLabel = (k) => ({ [allSplit]: "All test", test_seen: "Seen", test_similar: "Similar", test_novel: "Novel" }[k] || k);

  function renderResults(sub) {
    const results = sub.results || {};
    const splits = results.splits || {};
    const keys = splitOrder(Object.keys(splits));
    const card = $("results-card");
    if (!keys.length) { card.hidden = true; return; }
    card.hidden = false;
    if (!selectedSplit || !splits[selectedSplit]) selectedSplit = keys[0];
    $("res-splits").replaceChildren(...keys.map((k) => {
      const b = el("button", { type: "button", role: "tab", "aria-selected": String(k === selectedSplit), dataset: { split: k } }, splitLabel(k));
      b.addEventListener("click", () => { selectedSplit = k; renderResults(last); });
      return b;
    }));
    const table = $("res-table");
    table.replaceChildren(el("thead", {}, el("tr", {}, el("th", { scope: "col" }, "Split"),
      paperMetrics.map((m) => el("th", { scope: "col", class: "num" }, m)))),
    el("tbody", {}, keys.map((k) => {
      const s = splits[k], m = s.metrics, ci = s.ci || {};
      return el("tr", { dataset: { split: k } }, el("th", { scope: "row" }, splitLabel(k)), paperMetrics.map((name) =>
        el("td", { class: "num" }, pct(m[name]), ci[name] ? el("span", { class: "ci" }, `[${pct(ci[name][0])}, ${pct(ci[name][1])}]`) : null)));
    })));
    const cur = splits[selectedSplit], metrics = cur.metrics;
    const curve = Array.isArray(cur.curve) && cur.curve.length ? cur.curve : null;  // (topK, thresholds)
    const ks = Array.from({ length: topK }, (_, i) => i + 1);
    if (curve) SBPlot.lines($("plot-pk"), { title: "precision@k", x: ks, xLabel: "k (top-k suctions per view)",
      yLabel: "precision", xTicks: [1, ...ks.filter((k) => k % 10 === 0)],
      series: thresholds.map((t, j) => ({ name: `q ≥ ${t}`, values: curve.map((r) => r[j]) })) });
    else $("plot-pk").replaceChildren(el("p", { class: "hint" }, "No curve for this split."));
    SBPlot.lines($("plot-ap"), { title: "AP versus threshold", x: thresholds, xTicks: thresholds, xLabel: "quality threshold t",
      yLabel: "AP", markers: true, series: [
        { name: `top-${topK}`, values: thresholds.map((t) => metrics[`AP_${t}`]) },
        { name: "top-1", values: thresholds.map((t) => metrics[`AP_top1_${t}`]) }] });
    const fails = cur.failures || {};
    // "missing" (top-50 slots a view had no kept suction for) only when the evaluator reports some
    const shownFail = FAILURES.map((f) => [f, FAIL_COLORS[f[0]] || "#444"]).filter(([f]) => f[0] !== "missing" || fails.missing > 0);
    const counts = shownFail.map(([f]) => (isNum(fails[f[0]]) ? fails[f[0]] : 0));
    const total = counts.reduce((a, b) => a + b, 0);
    if (total > 0) SBPlot.bars($("plot-fail"), { title: "failure causes", labels: shownFail.map(([f]) => f[1]),
      colors: shownFail.map(([, c]) => c), rotate: true,
      values: counts.map((c) => c / total), yLabel: `share of top-${topK} slots`,
      valueFmt: (v) => `${(100 * v).toFixed(1)}% (${Math.round(v * total)})` });
    else $("plot-fail").replaceChildren(el("p", { class: "hint" }, "No failure breakdown available."));
    const scenes = Array.isArray(results.scenes) ? results.scenes.slice().sort((a, b) => a.scene_id - b.scene_id) : [];
    const shown = scenes.filter((s) => selectedSplit === allSplit || s.split === selectedSplit);
    $("scenes-figure").hidden = !shown.length;
    if (shown.length) SBPlot.bars($("plot-scenes"), { title: "AP per scene", labels: shown.map((s) => String(s.scene_id)),
      values: shown.map((s) => (s.metrics || {}).AP), colors: shown.map((s) => SPLIT_COLORS[s.split] || "#1f77b4"),
      yLabel: "AP", rotate: shown.length > 24, width: Math.max(360, $("plot-scenes").clientWidth || 900), height: 240 });
    $("detail-note").textContent = scenes.length ? "Bars are coloured by split (seen blue, similar green, novel orange)."
      : "Per-scene results are not shown for this benchmark (detail setting).";
    renderInspectLinks(sub, scenes);
  }

  let benchmarkInfo = null;
  async function renderInspectLinks(sub, scenes) {
    const node = $("inspect-links");
    if (!scenes.length || !sub.benchmark) { node.hidden = true; return; }
    if (benchmarkInfo === null) {
      try { benchmarkInfo = await api(`/benchmarks/${encodeURIComponent(sub.benchmark)}`); } catch (e) { benchmarkInfo = {}; }
    }
    if (benchmarkInfo.detail_level !== "full") { node.hidden = true; return; }
    node.hidden = false;
    node.replaceChildren("Inspect in 3-D: ", ...scenes.flatMap((s, i) => [i ? ", " : "", el("a", {
      href: `/view3d?${new URLSearchParams({ benchmark: sub.benchmark, scene: s.scene_id, camera: sub.camera, view: 0, submission: sub.id })}`,
    }, `scene ${s.scene_id}`)]));
  }

  let editFilled = false;
  function renderEdit(sub) {
    // owners and admins (the API decides for a pasted token; it answers 403 / 404 otherwise)
    const mayEdit = SB.token() || SB.isAdmin() || (SB.user() && SB.user() === sub.owner);
    $("edit-card").hidden = !mayEdit;
    if (!mayEdit || editFilled) return;
    editFilled = true;
    $("ed-method").value = sub.method_name || ""; $("ed-description").value = sub.description || "";
    $("ed-paper").value = sub.paper_url || ""; $("ed-code").value = sub.code_url || ""; $("ed-public").checked = !!sub.is_public;
  }
  $("edit-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const node = $("ed-result");
    try {
      const sub = await api(`/submissions/${encodeURIComponent(id)}`, { method: "PATCH", json: {
        method_name: $("ed-method").value.trim(), description: $("ed-description").value,
        paper_url: $("ed-paper").value.trim() || null, code_url: $("ed-code").value.trim() || null,
        is_public: $("ed-public").checked } });
      last = sub; renderStatus(sub);
      node.textContent = "Saved."; node.classList.remove("error");
    } catch (e) { node.textContent = `Could not save: ${e.message}`; node.classList.add("error"); }
  });

  async function poll() {
    try {
      const sub = await api(`/submissions/${encodeURIComponent(id)}`);
      last = sub;
      renderStatus(sub); renderEdit(sub); renderValidation(sub.validation_report); renderResults(sub);
      if (terminal.includes(sub.status)) { timer = null; return; }
    } catch (e) {
      $("sub-status").textContent = e.status === 404 ? "not found" : "error"; $("sub-status").dataset.status = "failed";
      $("sub-reason").textContent = e.status === 401 || e.status === 403 || e.status === 404
        ? `${e.message} (private submissions need the owner's login or token)` : e.message;
      if (e.status && e.status < 500 && e.status !== 429) { timer = null; return; }
    }
    timer = setTimeout(poll, POLL_MS);
  }
  $("sub-cancel").addEventListener("click", async () => {
    if (!confirm(`Cancel the evaluation of submission ${id}?`)) return;
    $("sub-cancel").disabled = true;
    try {
      const sub = await api(`/submissions/${encodeURIComponent(id)}/cancel`, { method: "POST" });
      last = sub; renderStatus(sub);
    } catch (e) {
      $("sub-reason").textContent = `Could not cancel: ${e.message}`;
    } finally { $("sub-cancel").disabled = false; }
  });
  poll();
})();
