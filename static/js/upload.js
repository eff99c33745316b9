/* Upload page: drag and drop one or many passage files, upload each through the API's
   ingestion endpoint with a progress bar, then follow the passage until it is analysed. */
(function () {
  "use strict";

  var KEY_STORE = "crossmon.gatewayKey";
  var POLL_MS = 1500;
  var queue = [];
  var active = 0;
  var MAX_PARALLEL = 3;
  var done = 0, failed = 0, total = 0;

  function $(id) { return document.getElementById(id); }

  function fmtSize(n) {
    if (n < 1024) { return n + " B"; }
    if (n < 1048576) { return (n / 1024).toFixed(1) + " kB"; }
    return (n / 1048576).toFixed(1) + " MB";
  }

  function summary() {
    $("upload-summary").textContent = total ? (done + " of " + total + " analysed" +
      (failed ? ", " + failed + " refused or failed" : "")) : "";
  }

  function setResult(row, cls, html) {
    var cell = row.querySelector(".result");
    cell.className = "result " + cls;
    cell.textContent = "";
    cell.insertAdjacentHTML("beforeend", html);
  }

  function esc(s) {
    return String(s).replace(/[&<>"']/g, function (c) {
      return { "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c];
    });
  }

  function poll(row, url, id) {
    fetch(url, { headers: { Accept: "application/json" } }).then(function (r) {
      return r.json();
    }).then(function (p) {
      var st = p.status;
      if (st === "queued" || st === "processing") {
        setResult(row, "res-wait", "passage <a href=\"/passages/" + id + "\">#" + id + "</a> " + esc(st) + " …");
        window.setTimeout(function () { poll(row, url, id); }, POLL_MS);
        return;
      }
      done += 1;
      var res = p.result || {};
      if (st === "done") {
        var txt = "analysed: max " + (res.max_disp_mm != null ? res.max_disp_mm.toFixed(2) + " mm" : "–") +
          (res.train_type ? ", " + esc(res.train_type) : "") +
          (res.speed_mps != null ? ", " + res.speed_mps.toFixed(1) + " m/s" : "");
        setResult(row, "res-ok", "<a href=\"/passages/" + id + "\">#" + id + "</a> " + txt);
      } else {
        failed += 1;
        setResult(row, "res-bad", "<a href=\"/passages/" + id + "\">#" + id + "</a> " + esc(st) +
          (p.reject_reason ? ": " + esc(p.reject_reason) : ""));
      }
      row.setAttribute("data-state", st);
      summary();
    }).catch(function () {
      window.setTimeout(function () { poll(row, url, id); }, POLL_MS * 2);
    });
  }

  function upload(item) {
    active += 1;
    var row = item.row;
    var code = $("upload-crossing").value;
    var key = $("upload-key").value.trim();
    var form = new FormData();
    form.append("file", item.file, item.file.name);
    var rec = $("upload-recorded").value;
    if (rec) { form.append("recorded_at", rec + (rec.length === 16 ? ":00" : "") + "Z"); }
    var fs = $("upload-fs").value;
    if (fs) { form.append("fs_hz", fs); }
    var xhr = new XMLHttpRequest();
    xhr.open("POST", "/api/v1/crossings/" + encodeURIComponent(code) + "/passages");
    // With a gateway key the upload is the gateway's; without, the signed-in engineer's
    // (session cookie + the session's CSRF token from GET /session/csrf).
    if (key) { xhr.setRequestHeader("Authorization", "Bearer " + key); }
    else { xhr.setRequestHeader("X-CSRF-Token", csrfToken); }
    xhr.setRequestHeader("Accept", "application/json");
    var bar = row.querySelector("progress");
    xhr.upload.addEventListener("progress", function (e) {
      if (e.lengthComputable) { bar.value = Math.round(100 * e.loaded / e.total); }
    });
    xhr.addEventListener("load", function () {
      bar.value = 100;
      var body = {};
      try { body = JSON.parse(xhr.responseText); } catch (e) { body = {}; }
      if (xhr.status === 200 || xhr.status === 202) {
        var id = body.passage_id;
        setResult(row, "res-wait", (body.duplicate ? "already stored as " : "accepted as ") +
          "<a href=\"/passages/" + id + "\">#" + id + "</a>, waiting for analysis …");
        poll(row, body.status_url || ("/api/v1/passages/" + id), id);
      } else {
        failed += 1; done += 1;
        row.setAttribute("data-state", "refused");
        setResult(row, "res-bad", "refused (" + xhr.status + "): " +
          esc(body.detail || body.title || xhr.statusText));
        summary();
      }
      next(-1);
    });
    xhr.addEventListener("error", function () {
      failed += 1; done += 1;
      setResult(row, "res-bad", "network error");
      summary();
      next(-1);
    });
    xhr.send(form);
  }

  function next(delta) {
    active += delta;
    while (active < MAX_PARALLEL && queue.length) { upload(queue.shift()); }
  }

  function addFiles(files) {
    window.sessionStorage.setItem(KEY_STORE, $("upload-key").value.trim());
    var tbody = $("upload-table").tBodies[0];
    Array.prototype.forEach.call(files, function (file) {
      var row = document.createElement("tr");
      row.innerHTML = "<td></td><td class=\"num\"></td><td><progress max=\"100\" value=\"0\"></progress></td>" +
        "<td class=\"result\">queued</td>";
      row.children[0].textContent = file.name;
      row.children[1].textContent = fmtSize(file.size);
      tbody.appendChild(row);
      queue.push({ file: file, row: row });
      total += 1;
    });
    summary();
    csrfReady.then(function () { next(0); });
  }

  var csrfToken = "";
  var csrfReady = fetch("/session/csrf", {
    headers: { Accept: "application/json" }, credentials: "same-origin"
  }).then(function (r) { return r.ok ? r.json() : {}; })
    .then(function (b) { csrfToken = b.csrf_token || ""; }, function () {});

  document.addEventListener("DOMContentLoaded", function () {
    var zone = $("dropzone");
    var input = $("upload-files");
    var saved = window.sessionStorage.getItem(KEY_STORE);
    if (saved) { $("upload-key").value = saved; }
    zone.addEventListener("click", function () { input.click(); });
    zone.addEventListener("keydown", function (e) {
      if (e.key === "Enter" || e.key === " ") { e.preventDefault(); input.click(); }
    });
    input.addEventListener("change", function () { addFiles(input.files); input.value = ""; });
    ["dragenter", "dragover"].forEach(function (ev) {
      zone.addEventListener(ev, function (e) { e.preventDefault(); zone.classList.add("over"); });
    });
    ["dragleave", "drop"].forEach(function (ev) {
      zone.addEventListener(ev, function (e) { e.preventDefault(); zone.classList.remove("over"); });
    });
    zone.addEventListener("drop", function (e) { addFiles(e.dataTransfer.files); });
    $("upload-form").addEventListener("submit", function (e) { e.preventDefault(); });
  });
})();
