/* crossmon dashboard: draws the plotly figures, sorts tables, refreshes while data arrives.
   No framework; served locally with plotly.js so the dashboard works offline. */
(function () {
  "use strict";

  var cache = {};  // one request per URL even when several plots share it (band endpoint)

  function getJSON(url) {
    if (!cache[url]) {
      cache[url] = fetch(url, { headers: { Accept: "application/json" } }).then(function (r) {
        if (!r.ok) {
          return r.text().then(function (t) { throw new Error(r.status + " " + t.slice(0, 200)); });
        }
        return r.json();
      });
    }
    return cache[url];
  }

  // Long trends are WebGL traces. Where plotly cannot draw them (GPU disabled, remote desktop,
  // a software renderer with a performance caveat) it leaves the plot empty with a notice; the
  // figure is then drawn again with the same traces as SVG.
  function asSvg(data) {
    return data.map(function (t) {
      return t.type === "scattergl" ? Object.assign({}, t, { type: "scatter" }) : t;
    });
  }

  function newPlot(el, fig, config) {
    return window.Plotly.newPlot(el, fig.data, fig.layout, config).then(function (gd) {
      if (!gd.querySelector(".no-webgl")) { return gd; }
      window.Plotly.purge(gd);
      return window.Plotly.newPlot(el, asSvg(fig.data), fig.layout, config);
    });
  }

  function drawFigure(el) {
    var url = el.getAttribute("data-figure");
    var key = el.getAttribute("data-key");
    el.classList.add("loading");
    getJSON(url).then(function (body) {
      var fig = key ? body[key] : body;
      el.classList.remove("loading");
      var config = { responsive: true, displaylogo: false,
        modeBarButtonsToRemove: ["select2d", "lasso2d"] };
      return newPlot(el, fig, config);
    }).catch(function (err) {
      el.classList.remove("loading");
      el.classList.add("failed");
      el.setAttribute("data-error", "could not load the figure: " + err.message);
    });
  }

  function cellValue(row, idx, type) {
    var cell = row.children[idx];
    if (!cell) { return ""; }
    var v = cell.getAttribute("data-sort");
    if (v === null) { v = cell.textContent.trim(); }
    if (type === "num") {
      var n = parseFloat(v);
      return isNaN(n) ? -Infinity : n;
    }
    return v.toLowerCase();
  }

  function makeSortable(table) {
    var heads = table.querySelectorAll("thead th");
    heads.forEach(function (th, idx) {
      if (th.classList.contains("nosort")) { return; }
      th.addEventListener("click", function () {
        var type = th.getAttribute("data-type") || "text";
        var asc = !th.classList.contains("sorted-asc");
        heads.forEach(function (h) { h.classList.remove("sorted-asc", "sorted-desc"); });
        th.classList.add(asc ? "sorted-asc" : "sorted-desc");
        var body = table.tBodies[0];
        var rows = Array.prototype.slice.call(body.rows);
        rows.sort(function (a, b) {
          var x = cellValue(a, idx, type), y = cellValue(b, idx, type);
          if (x < y) { return asc ? -1 : 1; }
          if (x > y) { return asc ? 1 : -1; }
          return 0;
        });
        rows.forEach(function (r) { body.appendChild(r); });
      });
    });
  }

  function autoRefresh() {
    var s = parseInt(document.body.getAttribute("data-refresh") || "0", 10);
    if (s > 0) {
      window.setTimeout(function () {
        // Do not reload under someone typing into a form.
        var a = document.activeElement;
        if (a && (a.tagName === "INPUT" || a.tagName === "TEXTAREA")) { autoRefresh(); return; }
        window.location.reload();
      }, s * 1000);
    }
  }

  document.addEventListener("DOMContentLoaded", function () {
    document.querySelectorAll("[data-figure]").forEach(drawFigure);
    document.querySelectorAll("table.sortable").forEach(makeSortable);
    autoRefresh();
  });
})();
