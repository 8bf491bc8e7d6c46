// wimucal page glue: the few things htmx does not do by itself.
// 1. Draw the plotly figures the server built (JSON in <script type="application/json">).
// 2. Let a barcode scanner (types the serial, then Enter) move to the next field instead of
//    submitting a half-filled form.
// 3. Extend the live charts from the run's server-sent "trace" events.
// 4. A button with data-toggles="<id>" shows or hides that element (the device page's
//    review rows), keeping aria-expanded true to what is shown.
(function () {
  "use strict";

  var PLOT_CONFIG = { responsive: true, displaylogo: false, scrollZoom: false };

  function drawFigures(root) {
    root.querySelectorAll("[data-figure]").forEach(function (target) {
      var source = document.getElementById(target.dataset.figure);
      if (!source) { return; }
      var figure = JSON.parse(source.textContent);
      Plotly.react(target, figure.data, figure.layout, PLOT_CONFIG);
      target.dataset.drawn = "true";
    });
  }

  function advanceOnEnter(event) {
    var field = event.target;
    if (event.key !== "Enter" || !field.matches("[data-enter-advances]")) { return; }
    event.preventDefault();
    field.dispatchEvent(new Event("change", { bubbles: true }));
    var fields = Array.prototype.filter.call(field.form.elements, function (el) {
      return !el.disabled && el.type !== "hidden" && el.tabIndex >= 0;
    });
    var next = fields[fields.indexOf(field) + 1];
    if (next) { next.focus(); }
  }

  // A trace event: {"<chart id>": {"x": [...], "y": {"<trace index>": [...]}}, ...}.
  // Each chart keeps its last `data-window-points` points so a long run stays fast to draw.
  function extendLiveCharts(message) {
    var update = JSON.parse(message.data);
    Object.keys(update).forEach(function (chartId) {
      var chart = document.getElementById(chartId);
      if (!chart || chart.dataset.drawn !== "true") { return; }
      var indices = Object.keys(update[chartId].y).map(Number);
      var xs = indices.map(function () { return update[chartId].x; });
      var ys = indices.map(function (i) { return update[chartId].y[i]; });
      Plotly.extendTraces(chart, { x: xs, y: ys }, indices, Number(chart.dataset.windowPoints));
    });
  }

  function toggleTarget(event) {
    var button = event.target.closest("[data-toggles]");
    if (!button) { return; }
    var target = document.getElementById(button.dataset.toggles);
    target.hidden = !target.hidden;
    button.setAttribute("aria-expanded", String(!target.hidden));
    if (!target.hidden) {
      var first = target.querySelector("textarea, input:not([type=hidden])");
      if (first) { first.focus(); }
    }
  }

  document.addEventListener("DOMContentLoaded", function () { drawFigures(document); });
  document.addEventListener("click", toggleTarget);
  document.addEventListener("htmx:afterSettle", function (event) { drawFigures(event.target); });
  document.addEventListener("keydown", advanceOnEnter);
  document.addEventListener("htmx:sseMessage", function (event) {
    if (event.detail && event.detail.type === "trace") { extendLiveCharts(event.detail); }
  });
})();
