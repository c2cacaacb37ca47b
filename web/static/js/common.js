/* SuctionBoard shared helpers: API calls with the stored token, DOM building, formatting. */
"use strict";
// `var`, so the helpers are also `window.SB`
var SB = (() => {
  const TOKEN_KEY = "suctionboard.token";
  const API = document.body.dataset.api || "/api/v1";
  /** Protocol and state facts rendered by the server (web/constants.py: evaluator.protocol,
   *  server.models) into base.html's #sb-constants block: metrics, paperMetrics, thresholds, topK,
   *  statuses, terminal, allSplit, testSplits, resultSplits, failures, protocolId. Nothing here
   *  repeats them. */
  const FACTS = JSON.parse((document.getElementById("sb-constants") || {}).textContent || "{}");

  function token() { try { return localStorage.getItem(TOKEN_KEY) || ""; } catch (e) { return ""; } }
  function setToken(t) {
    if (t) localStorage.setItem(TOKEN_KEY, t); else localStorage.removeItem(TOKEN_KEY);
    showTokenState();
  }
  function authHeaders() { const t = token(); return t ? { Authorization: "Bearer " + t } : {}; }
  /** The logged-in user's name ("" when anonymous) and the session's CSRF token (from the page). */
  const user = () => document.body.dataset.user || "";
  const isAdmin = () => document.body.dataset.admin === "true";
  function csrf() { const m = document.querySelector('meta[name="csrf-token"]'); return (m && m.content) || ""; }
  /** Headers proving the request's origin: X-CSRF-Token for cookie-authenticated unsafe requests. */
  function csrfHeaders(method) {
    const unsafe = !["GET", "HEAD", "OPTIONS"].includes(String(method || "GET").toUpperCase());
    return unsafe && !token() && csrf() ? { "X-CSRF-Token": csrf() } : {};
  }
  /** May this browser act as a user (a stored token or a login)? */
  const signedIn = () => !!(token() || user());

  class ApiError extends Error {
    constructor(status, message, body) { super(message); this.status = status; this.body = body; }
  }
  function errorText(body, fallback) {
    if (!body) return fallback;
    const d = body.detail !== undefined ? body.detail : body.message;
    if (typeof d === "string") return d;
    if (Array.isArray(d)) return d.map((x) => (x && x.msg) || JSON.stringify(x)).join("; ");
    if (d && typeof d === "object") return d.message || JSON.stringify(d);
    return fallback;
  }
  async function request(url, opts = {}) {
    const headers = Object.assign({ Accept: "application/json" }, authHeaders(), csrfHeaders(opts.method), opts.headers || {});
    if (opts.json !== undefined) { headers["Content-Type"] = "application/json"; opts = Object.assign({}, opts, { body: JSON.stringify(opts.json) }); }
    const resp = await fetch(url, Object.assign({ credentials: "same-origin" }, opts, { headers }));
    const text = await resp.text();
    let body = null;
    try { body = text ? JSON.parse(text) : null; } catch (e) { body = null; }
    if (!resp.ok) throw new ApiError(resp.status, errorText(body, resp.status + " " + resp.statusText), body);
    return body;
  }
  const api = (path, opts) => request(API + path, opts);

  function el(tag, attrs, ...children) {
    const node = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (v === null || v === undefined || v === false) continue;
      if (k === "class") node.className = v;
      else if (k === "text") node.textContent = v;
      else if (k.startsWith("on") && typeof v === "function") node.addEventListener(k.slice(2), v);
      else if (k === "dataset") Object.assign(node.dataset, v);
      else if (k === "style") node.style.cssText = v;  // CSSOM, not a style attribute: allowed by the CSP
      else node.setAttribute(k, v === true ? "" : v);
    }
    for (const c of children.flat()) {
      if (c === null || c === undefined || c === false) continue;
      node.append(c instanceof Node ? c : document.createTextNode(String(c)));
    }
    return node;
  }
  function listOf(body, ...keys) {
    if (Array.isArray(body)) return body;
    for (const k of keys.concat(["items", "results", "data"])) if (body && Array.isArray(body[k])) return body[k];
    return [];
  }
  const isNum = (x) => typeof x === "number" && isFinite(x);
  function pct(x, digits = 2) { return isNum(x) ? (100 * x).toFixed(digits) : "–"; }
  function date(s) {
    if (!s) return "–";
    const d = new Date(s);
    return isNaN(d) ? String(s) : d.toISOString().slice(0, 10);
  }
  function dateTime(s) {
    if (!s) return "–";
    const d = new Date(s);
    return isNaN(d) ? String(s) : d.toISOString().replace("T", " ").slice(0, 19) + " UTC";
  }
  function safeUrl(u) { return typeof u === "string" && /^https?:\/\//i.test(u) ? u : null; }
  function param(name) { return new URLSearchParams(location.search).get(name); }

  async function benchmarks() {
    const body = await api("/benchmarks");
    return listOf(body, "benchmarks").map((b) => (typeof b === "string" ? { name: b } : b));
  }
  async function fillBenchmarkSelect(select, wanted) {
    const list = await benchmarks();
    select.replaceChildren(...list.map((b) => el("option", { value: b.name, text: b.title || b.name })));
    if (wanted && list.some((b) => b.name === wanted)) select.value = wanted;
    return list;
  }

  function showTokenState() {
    const node = document.getElementById("token-state");
    if (node) node.textContent = token() ? "token stored" : user() ? "" : "no token";
  }
  /** A pre-session CSRF token for login / sign-up (sets the sb_csrf cookie). */
  async function presessionCsrf() { return (await api("/auth/csrf")).csrf_token; }
  async function logout() {
    // as the session (a stored token would otherwise authenticate the call and the session live on)
    try { await api("/auth/logout", { method: "POST", headers: { Authorization: "", "X-CSRF-Token": csrf() } }); }
    finally { location.assign("/"); }
  }
  document.addEventListener("DOMContentLoaded", () => {
    const b = document.getElementById("logout");
    if (b) b.addEventListener("click", logout);
  });
  function wireTokenForm(onChange) {
    const form = document.getElementById("token-form");
    if (!form) return;
    const input = document.getElementById("token-input");
    input.value = token();
    form.addEventListener("submit", (ev) => {
      ev.preventDefault(); setToken(input.value.trim()); if (onChange) onChange();
    });
    document.getElementById("token-clear").addEventListener("click", () => {
      input.value = ""; setToken(""); if (onChange) onChange();
    });
  }
  document.addEventListener("DOMContentLoaded", showTokenState);

  return { ...FACTS, API, ApiError, token, setToken, authHeaders, csrf, csrfHeaders,
    user, isAdmin, signedIn, presessionCsrf, logout, api, request, el,
    listOf, isNum, pct, date, dateTime, safeUrl, param, benchmarks, fillBenchmarkSelect, wireTokenForm };
})();
