/* My submissions page: the token owner's submissions, refreshed while any is still in progress. */
"use strict";
(() => {
  const { el, api, pct, date, isNum, terminal, allSplit } = SB;
  const $ = (id) => document.getElementById(id);
  let timer = null;
  const status = (msg, isError) => { $("mine-status").textContent = msg; $("mine-status").classList.toggle("error", !!isError); };

  /** AP over all scenes of the latest finished run (the list's summary: evaluator.results.Results). */
  function overallAP(sub) {
    const all = sub.summary && sub.summary.splits[allSplit];
    return all ? all.metrics.AP : null;
  }
  async function load() {
    clearTimeout(timer);
    const body = document.querySelector("#mine tbody");
    if (!SB.signedIn()) { body.replaceChildren(); status("Paste your API token above, or log in, to list your submissions."); return; }
    try {
      const list = SB.listOf(await api("/submissions"), "submissions");
      body.replaceChildren(...list.map((sub) => {
        const pr = sub.progress || {};
        const bench = sub.benchmark && typeof sub.benchmark === "object" ? sub.benchmark.name : sub.benchmark;
        return el("tr", { dataset: { submission: sub.id, status: sub.status } },
          el("td", {}, el("a", { href: `/submissions/${sub.id}` }, String(sub.id))),
          el("td", {}, sub.method_name || "–"), el("td", {}, bench || "–"), el("td", {}, sub.camera || "–"),
          el("td", {}, el("span", { class: "badge", dataset: { status: sub.status } }, sub.status),
            sub.status_reason ? el("span", { class: "reason" }, " " + sub.status_reason) : null),
          el("td", {}, isNum(pr.total) && pr.total ? `${pr.done || 0} / ${pr.total}` : "–"),
          el("td", { class: "num col-ap", hidden: !list.some((x) => isNum(overallAP(x))) }, pct(overallAP(sub))), el("td", {}, date(sub.submitted_at)));
      }));
      const anyAP = list.some((sub) => isNum(overallAP(sub)));
      for (const cell of document.querySelectorAll("#mine .col-ap")) cell.hidden = !anyAP;
      status(list.length ? `${list.length} submission${list.length === 1 ? "" : "s"}` : "No submissions yet.");
      if (list.some((s) => !terminal.includes(s.status))) timer = setTimeout(load, 2000);
    } catch (e) {
      body.replaceChildren();
      status(`Could not load your submissions: ${e.message}`, true);
    }
  }
  SB.wireTokenForm(load);
  load();
})();
