/* Log-in and sign-up pages: JSON posts with the pre-session CSRF token (the sb_csrf cookie). */
"use strict";
(() => {
  const $ = (id) => document.getElementById(id);
  const say = (id, msg, isError) => { const n = $(id); n.textContent = msg; n.classList.toggle("error", !!isError); };
  const retryNote = (e) => (e.status === 429 ? " (too many attempts: wait and try again)" : "");

  /** Where to go after logging in: the server renders only a same-origin ``next`` (web/redirects.py)
   *  into data-next; the browser's own URL parser checks it again, so nothing reaches location.assign
   *  that resolves to another origin (a backslash, tab or newline folded into "//host", or "//host"). */
  function safeNext() {
    const form = $("login-form");
    const raw = (form && form.dataset.next) || "/";
    try {
      const url = new URL(raw, location.origin);
      // the absolute URL, never its path alone: "/.//host" resolves to the path "//host", which as
      // a link would be another host; such paths are no page of this site either
      if (url.origin === location.origin && !url.pathname.startsWith("//")) return url.href;
    } catch (e) { /* unparsable: home */ }
    return "/";
  }

  const loginForm = $("login-form");
  if (loginForm) loginForm.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    $("login-submit").disabled = true;
    try {
      const csrf = await SB.presessionCsrf();
      await SB.api("/auth/login", { method: "POST", headers: { "X-CSRF-Token": csrf },
        json: { name: $("login-name").value.trim(), password: $("login-password").value } });
      say("login-result", "Logged in.");
      location.assign(safeNext());
    } catch (e) {
      say("login-result", e.message + retryNote(e), true);
    } finally { $("login-submit").disabled = false; }
  });

  const signupForm = $("signup-form");
  if (signupForm) signupForm.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    $("signup-submit").disabled = true;
    try {
      const csrf = await SB.presessionCsrf();
      const body = await SB.api("/auth/signup", { method: "POST", headers: { "X-CSRF-Token": csrf },
        json: { name: $("signup-name").value.trim(), email: $("signup-email").value.trim(), password: $("signup-password").value } });
      const node = $("signup-result");
      node.classList.remove("error");
      node.dataset.active = String(!!body.active);
      node.replaceChildren(body.message + " ", body.active ? SB.el("a", { href: "/login", id: "signup-login" }, "Log in") : "");
      signupForm.reset();
    } catch (e) {
      say("signup-result", e.message + retryNote(e), true);
    } finally { $("signup-submit").disabled = false; }
  });
})();
