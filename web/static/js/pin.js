/* Submission page: "Pin to leaderboard" for the owner of a finished, public submission.
   PUT / DELETE /api/v1/submissions/{id}/pin; whether it is pinned is read from the leaderboard's row.
   Kept apart from submission.js: it only waits for #sub-status to say "finished". */
"use strict";
(() => {
  const { api } = SB;
  const $ = (id) => document.getElementById(id);
  const sid = Number($("status-card").dataset.submission);
  let pinned = false;

  async function me() {
    if (SB.user()) return SB.user();
    if (!SB.token()) return "";
    try { return (await api("/me")).name; } catch (e) { return ""; }
  }
  function show(sub) {
    $("sub-pin").textContent = pinned ? "Unpin from the leaderboard" : "Pin to leaderboard";
    $("pin-text").textContent = pinned
      ? `The leaderboard shows this submission as the row of “${sub.method_name}”.`
      : `The leaderboard shows the best AP of “${sub.method_name}” unless you pin one submission.`;
  }

  async function init() {
    let sub;
    try { sub = await api(`/submissions/${sid}`); } catch (e) { return; }
    if (sub.status !== "finished" || !sub.is_public || sub.hidden || (await me()) !== sub.owner) return;
    const q = new URLSearchParams({ camera: sub.camera });
    try {
      const board = await api(`/leaderboards/${encodeURIComponent(sub.benchmark)}?${q}`);
      pinned = board.rows.some((r) => r.submission_id === sid && r.pinned);
    } catch (e) { return; }
    show(sub);
    $("pin-card").hidden = false;
    $("sub-pin").addEventListener("click", async () => {
      $("sub-pin").disabled = true;
      try {
        const r = await api(`/submissions/${sid}/pin`, { method: pinned ? "DELETE" : "PUT" });
        pinned = r.pinned;
        show(sub);
        $("pin-result").textContent = pinned ? "Pinned." : "Unpinned.";
      } catch (e) {
        $("pin-result").textContent = e.message;
      } finally {
        $("sub-pin").disabled = false;
      }
    });
  }
  // start once the page (submission.js) shows the submission finished: no extra request before that
  const statusNode = $("sub-status");
  if (statusNode.dataset.status === "finished") init();
  else {
    const watch = new MutationObserver(() => {
      if (statusNode.dataset.status === "finished") { watch.disconnect(); init(); }
    });
    watch.observe(statusNode, { attributes: true, attributeFilter: ["data-status"] });
  }
})();
