/* The demo's background set-up (benchmark generation, baseline seeding) as a banner on every page.
   Polls GET /api/v1/setup while a set-up runs; fires "suctionboard:setup" on each change so pages can
   refresh (the leaderboard reloads its rows as the baselines are evaluated). */
"use strict";
(() => {
  const STAGE_TEXT = {
    generating: "Generating the synthetic benchmark",
    registering: "Registering the benchmark",
    baselines: "Computing and uploading the baseline entries",
    evaluating: "Evaluating the baseline entries",
    failed: "The demo set-up failed",
  };
  const banner = document.getElementById("setup-banner");
  if (!banner) return;
  let last = "";
  async function poll() {
    let s;
    try { s = await SB.api("/setup"); } catch (e) { setTimeout(poll, 5000); return; }
    const key = `${s.stage}:${s.done}:${s.total}`;
    if (s.stage === "none" || s.stage === "done") {
      banner.hidden = true;
      if (last && key !== last) window.dispatchEvent(new CustomEvent("suctionboard:setup", { detail: s }));
      return;  // nothing (more) to follow
    }
    banner.hidden = false;
    banner.classList.toggle("error", s.stage === "failed");
    const text = banner.querySelector(".setup-text");
    const bar = banner.querySelector("progress");
    text.textContent = `${STAGE_TEXT[s.stage] || s.stage}${s.total ? ` (${s.done}/${s.total})` : ""}${s.message ? ": " + s.message : ""}`;
    if (s.total) { bar.max = s.total; bar.value = s.done; bar.hidden = false; } else { bar.hidden = true; }
    if (key !== last) { last = key; window.dispatchEvent(new CustomEvent("suctionboard:setup", { detail: s })); }
    if (s.stage !== "failed") setTimeout(poll, 2000);
  }
  document.addEventListener("DOMContentLoaded", poll);
})();
