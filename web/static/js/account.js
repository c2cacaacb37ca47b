/* Account page: named API tokens (create: secret shown once; revoke) and the password change. */
"use strict";
(() => {
  const { el, api, dateTime } = SB;
  const $ = (id) => document.getElementById(id);
  const say = (id, msg, isError) => { const n = $(id); n.textContent = msg; n.classList.toggle("error", !!isError); };
  // this page acts as the logged-in user, never as a token pasted elsewhere
  const call = (path, opts = {}) => SB.request(SB.API + path, Object.assign({}, opts, {
    headers: Object.assign({ Authorization: "", "X-CSRF-Token": SB.csrf() }, opts.headers || {}) }));

  async function load() {
    try {
      const rows = await call("/me/tokens");
      $("tokens").querySelector("tbody").replaceChildren(...rows.map((t) => el("tr", { dataset: { token: t.id, revoked: String(t.revoked) } },
        el("td", {}, t.name || "–"), el("td", {}, el("code", {}, t.prefix + "…")), el("td", {}, dateTime(t.created_at)),
        el("td", { class: "last-used" }, t.last_used_at ? dateTime(t.last_used_at) : "never"), el("td", {}, dateTime(t.expires_at)),
        el("td", {}, t.revoked ? "revoked" : "active"),
        el("td", {}, t.revoked ? "" : el("button", { type: "button", class: "secondary revoke", onclick: () => revoke(t) }, "Revoke")))));
      say("tokens-status", rows.length ? `${rows.length} token${rows.length === 1 ? "" : "s"}` : "No tokens yet.");
    } catch (e) { say("tokens-status", `Could not list tokens: ${e.message}`, true); }
  }
  async function revoke(t) {
    if (!confirm(`Revoke token "${t.name}" (${t.prefix}…)? Clients using it stop working.`)) return;
    try { await call(`/me/tokens/${t.id}`, { method: "DELETE" }); await load(); } catch (e) { say("tokens-status", e.message, true); }
  }
  $("token-create-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    try {
      const t = await call("/me/tokens", { method: "POST", json: { name: $("token-name").value.trim() } });
      $("token-secret").textContent = t.token; $("token-secret-box").hidden = false;
      $("token-name").value = "";
      await load();
    } catch (e) { say("tokens-status", `Could not create the token: ${e.message}`, true); }
  });
  $("token-copy").addEventListener("click", () => {
    if (navigator.clipboard) navigator.clipboard.writeText($("token-secret").textContent).catch(() => {});
  });
  $("password-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    try {
      const s = await call("/auth/password", { method: "POST", json: { current_password: $("pw-current").value,
        new_password: $("pw-new").value, revoke_tokens: $("pw-revoke-tokens").checked } });
      const m = document.querySelector('meta[name="csrf-token"]');
      if (m && s.csrf_token) m.content = s.csrf_token;  // the new session's token
      ev.target.reset();
      say("pw-result", "Password changed; other sessions were logged out." +
        (s.tokens_revoked ? ` ${s.tokens_revoked} API token(s) revoked.` : ""));
      if (s.tokens_revoked) await load();
    } catch (e) { say("pw-result", e.message, true); }
  });
  load();
})();
