/* Admin console: users, submissions, benchmarks and the audit log, all through the JSON API
   (cookie session + X-CSRF-Token; a token pasted on other pages is not used here). */
"use strict";
(() => {
  const { el, dateTime, terminal } = SB;
  const $ = (id) => document.getElementById(id);
  const say = (msg, isError) => { $("admin-status").textContent = msg; $("admin-status").classList.toggle("error", !!isError); };
  const call = (path, opts = {}) => SB.request(SB.API + path, Object.assign({}, opts, {
    headers: Object.assign({ Authorization: "", "X-CSRF-Token": SB.csrf() }, opts.headers || {}) }));
  const button = (label, cls, fn) => el("button", { type: "button", class: `secondary ${cls}`, onclick: fn }, label);
  async function act(label, fn) {
    try { await fn(); say(`${label}: done.`); } catch (e) { say(`${label}: ${e.message}`, true); }
    await Promise.all([loadUsers(), loadSubs(), loadBenchmarks()]); await loadAudit();
  }

  const userState = (u) => (u.is_disabled ? "disabled" : u.is_approved ? "active" : "pending");
  async function loadUsers() {
    const q = new URLSearchParams();
    if ($("users-state").value) q.set("state", $("users-state").value);
    if ($("users-q").value.trim()) q.set("q", $("users-q").value.trim());
    const body = await call(`/admin/users?${q}`);
    $("users").querySelector("tbody").replaceChildren(...body.items.map((u) => {
      const patch = (label, change) => () => act(`${label} ${u.name}`, () => call(`/admin/users/${u.id}`, { method: "PATCH", json: change }));
      return el("tr", { dataset: { user: u.name, state: userState(u), admin: String(u.is_admin) } },
        el("td", {}, String(u.id)), el("td", {}, u.name), el("td", {}, u.email || "–"),
        el("td", {}, el("span", { class: "badge", dataset: { status: userState(u) === "active" ? "finished" : "failed" } }, userState(u))),
        el("td", {}, u.is_admin ? "yes" : "no"), el("td", {}, dateTime(u.created_at)),
        el("td", { class: "actions" },
          !u.is_approved ? button("Approve", "approve", patch("Approve", { is_approved: true })) : null,
          u.is_disabled ? button("Enable", "enable", patch("Enable", { is_disabled: false }))
            : button("Disable", "disable", patch("Disable", { is_disabled: true })),
          u.is_admin ? button("Remove admin", "demote", patch("Remove admin rights of", { is_admin: false }))
            : button("Make admin", "promote", patch("Make admin", { is_admin: true })),
          button("Reset password", "reset", () => resetPassword(u))));
    }));
  }
  async function resetPassword(u) {
    const pw = prompt(`New password for ${u.name} (leave empty to generate one):`, "");
    if (pw === null) return;
    await act(`Reset password of ${u.name}`, async () => {
      const r = await call(`/admin/users/${u.id}/password`, { method: "POST", json: pw ? { password: pw } : {} });
      const node = $("reset-result");
      node.replaceChildren(`Password of ${u.name} reset (${r.sessions_ended} session(s) ended)`,
        r.password ? el("span", {}, ": new password ", el("code", { id: "reset-password" }, r.password), " (shown once)") : ".");
    });
  }

  async function loadSubs() {
    const q = new URLSearchParams({ all: "true", limit: "100" });
    if ($("subs-owner").value.trim()) q.set("owner", $("subs-owner").value.trim());
    for (const [k, id] of [["benchmark", "subs-benchmark"], ["status", "subs-status"]]) if ($(id).value) q.set(k, $(id).value);
    const body = await call(`/submissions?${q}`);
    $("subs").querySelector("tbody").replaceChildren(...body.items.map((s) => {
      const patch = (label, change) => () => act(`${label} submission ${s.id}`, () => call(`/submissions/${s.id}`, { method: "PATCH", json: change }));
      const post = (label, verb) => () => act(`${label} submission ${s.id}`, () => call(`/submissions/${s.id}/${verb}`, { method: "POST" }));
      const flags = [s.is_public ? "public" : "private", s.hidden ? "hidden" : null, s.is_baseline ? "baseline" : null].filter(Boolean).join(", ");
      return el("tr", { dataset: { submission: s.id, status: s.status, hidden: String(s.hidden), baseline: String(s.is_baseline) } },
        el("td", {}, el("a", { href: `/submissions/${s.id}` }, String(s.id))), el("td", {}, s.method_name),
        el("td", {}, s.owner), el("td", {}, `${s.benchmark}/${s.camera}`),
        el("td", {}, el("span", { class: "badge", dataset: { status: s.status } }, s.status)), el("td", { class: "flags" }, flags),
        el("td", { class: "actions" },
          button(s.hidden ? "Unhide" : "Hide", "hide", patch(s.hidden ? "Unhide" : "Hide", { hidden: !s.hidden })),
          button(s.is_baseline ? "Unmark baseline" : "Mark baseline", "baseline", patch("Baseline flag of", { is_baseline: !s.is_baseline })),
          terminal.includes(s.status) ? button("Rerun", "rerun", post("Rerun", "rerun")) : button("Cancel", "cancel", post("Cancel", "cancel"))));
    }));
  }

  async function loadBenchmarks() {
    const list = await call("/benchmarks");
    const sel = $("subs-benchmark"), keep = sel.value;
    sel.replaceChildren(el("option", { value: "" }, "all"), ...list.map((b) => el("option", { value: b.name }, b.name)));
    sel.value = keep;
    $("benchmarks").querySelector("tbody").replaceChildren(...list.map((b) => {
      const level = el("select", { class: "level", "aria-label": `detail level of ${b.name}` },
        ["none", "per_scene", "full"].map((v) => el("option", { value: v, selected: v === b.detail_level }, v)));
      const failed = el("input", { type: "checkbox", class: "include-failed", "aria-label": "include failed" });
      return el("tr", { dataset: { benchmark: b.name, level: b.detail_level } }, el("td", {}, b.name), el("td", {}, b.cameras.join(", ")),
        el("td", {}, Object.entries(b.scene_counts).map(([k, v]) => `${k} ${v}`).join(", ")),
        el("td", {}, level, button("Set", "set-level", () => act(`Detail level of ${b.name}`,
          () => call(`/admin/benchmarks/${encodeURIComponent(b.name)}`, { method: "PATCH", json: { detail_level: level.value } })))),
        el("td", {}, button("Rerun all finished", "bulk-rerun", () => {
          if (!confirm(`Re-evaluate every finished submission of ${b.name}?`)) return;
          act(`Bulk rerun of ${b.name}`, async () => {
            const r = await call(`/benchmarks/${encodeURIComponent(b.name)}/rerun?include_failed=${failed.checked}`, { method: "POST" });
            say(`Bulk rerun of ${b.name}: ${r.count} submission(s).`);
          });
        }), el("label", {}, failed, " and failed")));
    }));
  }

  const AUDIT_PAGE = 50;
  let auditOffset = 0;
  async function loadAudit() {
    const q = new URLSearchParams({ limit: String(AUDIT_PAGE), offset: String(auditOffset), by: $("audit-by").value });
    if ($("audit-actor").value.trim()) q.set("actor", $("audit-actor").value.trim());
    if ($("audit-action").value.trim()) q.set("action", $("audit-action").value.trim());
    const body = await call(`/admin/audit?${q}`);
    $("audit").querySelector("tbody").replaceChildren(...body.items.map((a) => el("tr", { dataset: { action: a.action } },
      el("td", {}, dateTime(a.at)), el("td", {}, a.actor), el("td", {}, el("code", {}, a.action)), el("td", {}, a.target),
      el("td", {}, a.details ? JSON.stringify(a.details) : ""))));
    const last = Math.min(body.offset + body.items.length, body.total);
    $("audit-page").textContent = body.total ? `${body.offset + 1}–${last} of ${body.total}` : "no entries";
    $("audit-prev").disabled = body.offset === 0;
    $("audit-next").disabled = last >= body.total;
  }
  const pageAudit = (delta) => { auditOffset = Math.max(0, auditOffset + delta); loadAudit().catch((e) => say(e.message, true)); };
  $("audit-prev").addEventListener("click", () => pageAudit(-AUDIT_PAGE));
  $("audit-next").addEventListener("click", () => pageAudit(AUDIT_PAGE));
  $("audit-filter").addEventListener("submit", (ev) => { ev.preventDefault(); auditOffset = 0; loadAudit().catch((e) => say(e.message, true)); });

  $("users-filter").addEventListener("submit", (ev) => { ev.preventDefault(); loadUsers().catch((e) => say(e.message, true)); });
  $("subs-filter").addEventListener("submit", (ev) => { ev.preventDefault(); loadSubs().catch((e) => say(e.message, true)); });
  $("bench-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    act(`Register ${$("bench-name").value}`, () => call("/admin/benchmarks", { method: "POST", json: {
      name: $("bench-name").value.trim(), root: $("bench-root").value.trim(), detail_level: $("bench-level").value,
      update: $("bench-update").checked } }));
  });
  Promise.all([loadUsers(), loadSubs(), loadBenchmarks(), loadAudit()]).then(() => say("Loaded.")).catch((e) => say(e.message, true));
})();
