/* Upload page: token, benchmark choice, multipart upload via XMLHttpRequest with a progress bar. */
"use strict";
(() => {
  const { el } = SB;
  const $ = (id) => document.getElementById(id);
  let xhr = null;
  SB.wireTokenForm();

  const result = (msg, isError, link) => {
    const node = $("up-result");
    node.replaceChildren(msg, link || "");
    node.classList.toggle("error", !!isError);
  };
  function setProgress(fraction) {
    const p = Math.max(0, Math.min(100, Math.round(100 * fraction)));
    $("up-progress").value = p; $("up-progress-text").textContent = `${p}%`;
  }
  function benchmarkCameras(list) {
    const b = list.find((x) => x.name === $("up-benchmark").value);
    const cams = b && Array.isArray(b.cameras) && b.cameras.length ? b.cameras : ["realsense", "kinect"];
    for (const o of $("up-camera").options) o.disabled = !cams.includes(o.value);
    if (!cams.includes($("up-camera").value)) $("up-camera").value = cams[0];
  }
  SB.fillBenchmarkSelect($("up-benchmark"), SB.param("benchmark")).then((list) => {
    benchmarkCameras(list);
    $("up-benchmark").addEventListener("change", () => benchmarkCameras(list));
    if (!list.length) result("No benchmark is registered on this server yet.", true);
  }).catch((e) => result(`Could not list benchmarks: ${e.message}`, true));

  function errorMessage(x) {
    let body = null;
    try { body = JSON.parse(x.responseText); } catch (e) { body = null; }
    let d = body && (body.detail !== undefined ? body.detail : body.message);
    if (Array.isArray(d)) d = d.map((v) => (v && v.msg) || JSON.stringify(v)).join("; ");
    else if (d && typeof d === "object") d = d.message || JSON.stringify(d);
    const prefix = { 401: "Not authorised (log in or check your token)", 403: "Forbidden", 413: "Archive too large",
      429: "Quota exceeded" }[x.status] || `Upload failed (${x.status || "network error"})`;
    return d ? `${prefix}: ${d}` : prefix;
  }

  $("upload-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    const form = ev.target;
    if (!SB.signedIn()) { result("Log in or paste your API token first.", true); $("token-input").focus(); return; }
    const file = $("up-file").files[0];
    if (!file) { result("Choose an archive file.", true); return; }
    const data = new FormData();
    for (const name of ["benchmark", "camera", "method_name", "description", "paper_url", "code_url"]) {
      const v = form.elements[name].value.trim();
      if (v) data.append(name, v);
    }
    data.append("is_public", $("up-public").checked ? "true" : "false");
    data.append("file", file, file.name);
    xhr = new XMLHttpRequest();
    xhr.open("POST", `${SB.API}/submissions`);
    for (const [k, v] of Object.entries(Object.assign(SB.authHeaders(), SB.csrfHeaders("POST")))) xhr.setRequestHeader(k, v);
    xhr.setRequestHeader("Accept", "application/json");
    xhr.upload.onprogress = (e) => { if (e.lengthComputable) setProgress(e.loaded / e.total); };
    xhr.onload = () => {
      $("up-submit").disabled = false; $("up-cancel").hidden = true;
      if (xhr.status >= 200 && xhr.status < 300) {
        setProgress(1);
        let body = {};
        try { body = JSON.parse(xhr.responseText); } catch (e) { body = {}; }
        const sid = body.id !== undefined ? body.id : body.submission_id;
        const href = `/submissions/${sid}`;
        result(`Uploaded as submission ${sid}${body.reused_from ? " (identical archive: evaluation reused)" : ""}. `, false,
          el("a", { href, id: "up-link" }, "Follow its progress"));
        setTimeout(() => location.assign(href), 700);
      } else {
        result(errorMessage(xhr), true);
      }
    };
    xhr.onerror = () => { $("up-submit").disabled = false; $("up-cancel").hidden = true; result(errorMessage(xhr), true); };
    xhr.onabort = () => { $("up-submit").disabled = false; $("up-cancel").hidden = true; result("Upload aborted.", true); };
    $("up-progress-block").hidden = false; setProgress(0);
    $("up-submit").disabled = true; $("up-cancel").hidden = false;
    result(`Uploading ${file.name} (${(file.size / 1048576).toFixed(1)} MiB)…`);
    xhr.send(data);
  });
  $("up-cancel").addEventListener("click", () => { if (xhr) xhr.abort(); });
})();
