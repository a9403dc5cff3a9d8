// v2v diagnose report: draws the embedded Plotly figures, the frame view a click selects, and
// makes the tables sortable. Everything it needs is in the page (#v2v-data); no network.
(function () {
  "use strict";
  const data = JSON.parse(document.getElementById("v2v-data").textContent);
  const views = data.views;
  const RADIANCE = "radiance, W m⁻² sr⁻¹";
  // matplotlib's inferno (plotly.js has no built-in perceptual black-to-yellow scale).
  const INFERNO = [[0, "#000004"], [0.1, "#160b39"], [0.2, "#420a68"], [0.3, "#6a176e"],
                   [0.4, "#932667"], [0.5, "#bc3754"], [0.6, "#dd513a"], [0.7, "#f37819"],
                   [0.8, "#fca50a"], [0.9, "#f6d746"], [1, "#fcffa4"]];

  function markers(lamp, labels) {
    // Measured centroid and both models' predicted centroids, each named in the legend. Image
    // coordinates have their origin at the top-left pixel corner; heatmap cell j is centred on j.
    const pt = (uv, name, symbol, color, size) => ({
      type: "scatter", mode: "markers", x: [uv[0] - 0.5], y: [uv[1] - 0.5], name: name,
      marker: {symbol: symbol, color: color, size: size, line: {width: 2, color: color}},
      hovertemplate: name + ": u = " + uv[0].toFixed(2) + ", v = " + uv[1].toFixed(2) +
                     " px<extra></extra>"});
    const out = [pt(lamp.uv_measured, "measured centroid", "cross-thin", "#00e000", 14)];
    if (labels.final !== labels.model) {
      out.push(pt(lamp.uv_model, "predicted: " + labels.model, "circle-open", "#ff9900", 10));
    }
    out.push(pt(lamp.uv_final, "predicted: " + labels.final, "x-thin", "#00d0ff", 12));
    return out;
  }

  function heatmap(z, lamp, colorscale, title, symmetric, zmax) {
    const xs = z[0].map((_, j) => lamp.c0 + j), ys = z.map((_, i) => lamp.r0 + i);
    const t = {type: "heatmap", z: z, x: xs, y: ys, colorscale: colorscale,
               colorbar: {title: {text: title, side: "right"}, thickness: 12, len: 0.9},
               hovertemplate: "u = %{x}, v = %{y}<br>%{z:.4g}<extra></extra>"};
    if (symmetric) { t.zmid = 0; t.zmin = -zmax; t.zmax = zmax; } else { t.zmin = 0; t.zmax = zmax; }
    return t;
  }

  function maxAbs(z) {
    let m = 0;
    for (const row of z) for (const v of row) if (v !== null && Math.abs(v) > m) m = Math.abs(v);
    return m || 1;
  }

  function panel(parent, title, traces, showLegend) {
    // The markers' legend is one line above the panels (#frame-legend): equal panel sizes.
    const div = document.createElement("div");
    div.className = "panel";
    parent.appendChild(div);
    Plotly.newPlot(div, traces, {
      title: {text: title, font: {size: 12}}, margin: {l: 45, r: 10, t: 40, b: 35},
      xaxis: {title: {text: "u, px"}, constrain: "domain"},
      yaxis: {title: {text: "v, px"}, autorange: "reversed", scaleanchor: "x"},
      showlegend: showLegend, legend: {orientation: "h", y: -0.25, font: {size: 10}}},
      {displayModeBar: false, responsive: true});
  }

  function missing(parent, text) {
    const div = document.createElement("div");
    div.className = "missing";
    div.textContent = text;
    parent.appendChild(div);
  }

  function showFrame(fid) {
    const f = views.frames[fid];
    const view = document.getElementById("frame-view");
    if (!f || !view) return;
    view.innerHTML = "";
    const labels = views.labels;
    const title = document.getElementById("frame-title");
    title.textContent =
      "Frame " + fid + ": " + (f.rendered ? "measured, rendered prediction of model " +
      labels.final + " and their difference" : "measured (no rendered prediction)") +
      ", around each lamp (false colour: linear radiance). " +
      "Click a point in the plots above to show another frame. ";
    const legend = document.createElement("div");
    legend.id = "frame-legend";
    const keys = [["#00e000", "+", "measured centroid"]];
    if (labels.final !== labels.model) keys.push(["#ff9900", "○", "predicted: " + labels.model]);
    keys.push(["#00d0ff", "×", "predicted: " + labels.final]);
    for (const [color, sym, text] of keys) {
      const item = document.createElement("span");
      item.innerHTML = '<b style="color:' + color + ';font-size:140%">' + sym + "</b> ";
      item.appendChild(document.createTextNode(text));
      item.style.marginRight = "2em";
      legend.appendChild(item);
    }
    const link = document.createElement("a");
    link.href = f.exr;
    link.textContent = "The frame's EXR file.";
    title.appendChild(link);
    title.appendChild(legend);
    f.lamps.forEach((lamp, k) => {
      const side = k === 0 ? "left" : "right";
      const zmax = Math.max(maxAbs(lamp.measured), lamp.predicted ? maxAbs(lamp.predicted) : 0);
      panel(view, fid + ", " + side + " lamp: measured",
            [heatmap(lamp.measured, lamp, INFERNO, RADIANCE, false, zmax)].concat(markers(lamp, labels)),
            false);
      if (lamp.predicted) {
        panel(view, side + " lamp: rendered prediction, model " + labels.final,
              [heatmap(lamp.predicted, lamp, INFERNO, RADIANCE, false, zmax)].concat(markers(lamp, labels)),
              false);
        panel(view, side + " lamp: difference, measured − prediction",
              [heatmap(lamp.difference, lamp, "RdBu", "measured − predicted, W m⁻² sr⁻¹", true,
                       maxAbs(lamp.difference))].concat(markers(lamp, labels)), false);
      } else {
        const why = data.no_prediction;  // what diagnose did (page.rendering_text)
        missing(view, why);
        missing(view, why);
      }
    });
  }

  for (const [id, fig] of Object.entries(data.figures)) {
    const div = document.getElementById(id);
    if (!div) continue;
    Plotly.newPlot(div, fig.data, fig.layout, {displaylogo: false, responsive: true});
    div.on("plotly_click", (ev) => {
      const p = ev.points && ev.points[0];
      if (p && p.customdata) showFrame(p.customdata[0]);
    });
  }
  if (views && data.worst_frame) showFrame(data.worst_frame);

  // Sortable tables: click a header; numbers sort as numbers, the rest as text.
  document.querySelectorAll("table.sortable").forEach((table) => {
    table.querySelectorAll("th").forEach((th, col) => {
      th.addEventListener("click", () => {
        const body = table.tBodies[0];
        const asc = th.dataset.order !== "asc";
        table.querySelectorAll("th").forEach((h) => delete h.dataset.order);
        th.dataset.order = asc ? "asc" : "desc";
        const key = (tr) => {
          const t = tr.cells[col].textContent.trim();
          const n = parseFloat(t);
          return isNaN(n) ? t : n;
        };
        const rows = Array.from(body.rows);
        rows.sort((a, b) => {
          const x = key(a), y = key(b);
          const c = (typeof x === "number" && typeof y === "number") ? x - y : String(x).localeCompare(String(y));
          return asc ? c : -c;
        });
        rows.forEach((r) => body.appendChild(r));
      });
    });
  });
  window.v2vShowFrame = showFrame;
})();
