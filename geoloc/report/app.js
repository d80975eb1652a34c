// geoloc report: draws the run embedded in #geoloc-data with Leaflet (inlined above this script).
// window.geolocReport exposes what was drawn (for checks in a browser) and is ready once the map is drawn.
(function () {
  "use strict";
  var D = JSON.parse(document.getElementById("geoloc-data").textContent);
  var R = window.geolocReport = {ready: false, drawn: {}, geojsonDrawn: 0, entries: [], groups: {}, map: null};

  var STATUS_COLOURS = {localized: "#1a9850", weak: "#f98e09", not_localized: "#d73027"};
  var OTHER_STATUS = "#7b3294";
  var LAYERS = [["references", "Reference tiles"], ["photos", "Placed photos"], ["footprints", "Footprints"],
                ["uncertainty", "Uncertainty ellipses"], ["centres", "View centres"],
                ["truth", "Ground-truth centres"], ["gps", "GPS prior track"], ["track", "Localized track"],
                ["cand_ok", "Candidates accepted"], ["cand_rej", "Candidates rejected"]];
  var KIND_LAYER = {footprint: "footprints", uncertainty: "uncertainty", centre: "centres",
                    truth: "truth", trajectory: "gps",
                    localized_track: "track", candidate_accepted: "cand_ok", candidate_rejected: "cand_rej"};

  function esc(v) {
    return String(v).replace(/[&<>"']/g, function (c) {
      return {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;"}[c];
    });
  }
  function num(v, digits) { return v === null || v === undefined ? "–" : Number(v).toFixed(digits); }
  function statusColour(s) { return STATUS_COLOURS[s] || OTHER_STATUS; }
  function el(tag, attrs, text) {
    var e = document.createElement(tag);
    Object.keys(attrs || {}).forEach(function (k) { e.setAttribute(k, attrs[k]); });
    if (text !== undefined) e.textContent = text;
    return e;
  }

  // ---------------------------------------------------------------------------- tables, notes, settings
  document.getElementById("title").textContent = D.title;
  var notes = document.getElementById("notes");
  D.notes.forEach(function (n) { notes.appendChild(el("li", {}, n)); });
  if (!D.notes.length) notes.appendChild(el("li", {}, "nothing simplified: every item is drawn as written"));
  function table(t, parent) {
    var box = el("section", {"class": "run-table"});
    box.appendChild(el("h3", {}, t.title));
    var tab = el("table"), head = el("tr");
    t.columns.forEach(function (c) { head.appendChild(el("th", {}, c)); });
    tab.appendChild(head);
    t.rows.forEach(function (row) {
      var tr = el("tr");
      row.forEach(function (c) { tr.appendChild(el("td", {}, c)); });
      tab.appendChild(tr);
    });
    box.appendChild(tab);
    parent.appendChild(box);
  }
  var tables = document.getElementById("tables");
  D.tables.forEach(function (t) { table(t, tables); });
  table({title: "Settings (run.json)", columns: ["setting", "value"], rows: D.settings},
        document.getElementById("settings"));

  var hasMap = D.features.length || D.photos.length || D.references.length;
  if (!hasMap) {
    document.getElementById("map-area").style.display = "none";
    finish();
    return;
  }

  // ---------------------------------------------------------------------------- map and layers
  var map = R.map = L.map("map", {preferCanvas: true, zoomSnap: 0.25});
  if (D.basemap) L.tileLayer(D.basemap, {maxZoom: 22}).addTo(map);
  LAYERS.forEach(function (l) { R.groups[l[0]] = L.layerGroup(); });

  function latlngs(coords, depth) {
    return depth === 0 ? [coords[1], coords[0]] : coords.map(function (c) { return latlngs(c, depth - 1); });
  }
  function itemPopup(i, extra) {
    var it = D.items[i], rows = [["id", it.id], ["status", it.status], ["reason", it.reason || "–"],
                                 ["aligner", it.aligner || "–"], ["inliers", it.inliers === null ? "–" : it.inliers],
                                 ["pair confidence", num(it.pair_confidence, 3)],
                                 ["uncertainty (m, 95 %)", num(it.uncertainty_m, 1)],
                                 ["centre error (m)", num(it.error_m, 1)]];
    if (extra && extra.rank !== undefined) {
      rows.push(["candidate rank", extra.rank], ["candidate status", extra.status],
                ["candidate reason", extra.reason || "–"], ["candidate inliers", extra.inliers],
                ["candidate pair confidence", num(extra.pair_confidence, 3)]);
    }
    return "<table class='popup'>" + rows.map(function (r) {
      return "<tr><th>" + esc(r[0]) + "</th><td>" + esc(r[1]) + "</td></tr>";
    }).join("") + "</table>";
  }
  function style(f, item) {
    var colour = item ? statusColour(item.status) : "#2c7fb8";
    switch (f.k) {
      case "footprint": return {color: colour, weight: 2, fillOpacity: 0.08};
      case "uncertainty": return {color: colour, weight: 1, dashArray: "4 3", fillOpacity: 0.15};
      case "trajectory": return {color: "#555", weight: 2, dashArray: "6 4"};
      case "localized_track": return {color: "#08519c", weight: 2};
      case "candidate_accepted": return {color: "#2166ac", weight: 2, fillOpacity: 0.04};
      case "candidate_rejected": return {color: "#969696", weight: 1, dashArray: "3 4", fillOpacity: 0.02};
      case "truth":
        return {radius: 5, color: "#000", weight: 2, fillColor: "#fff", fillOpacity: 1};
      default: return {radius: 4, color: colour, weight: 1, fillColor: colour, fillOpacity: 0.9};
    }
  }
  function shapeOf(f, st) {
    var g = f.g, t = g.type;
    if (t === "Point") return L.circleMarker(latlngs(g.coordinates, 0), st);
    if (t === "LineString") return L.polyline(latlngs(g.coordinates, 1), st);
    if (t === "MultiLineString") return L.polyline(latlngs(g.coordinates, 2), st);
    if (t === "Polygon") return L.polygon(latlngs(g.coordinates, 2), st);
    if (t === "MultiPolygon") return L.polygon(latlngs(g.coordinates, 3), st);
    throw new Error("unsupported geometry " + t);
  }
  function zoomTo(layer) {
    if (layer.getBounds) map.fitBounds(layer.getBounds(), {maxZoom: 19, padding: [40, 40]});
    else map.setView(layer.getLatLng(), Math.max(map.getZoom(), 15));
  }
  function bindItem(layer, i, extra) {
    if (i < 0) return;
    layer.bindPopup(function () { return itemPopup(i, extra); });
    layer.on("click", function () { zoomTo(layer); layer.openPopup(); });
  }

  D.features.forEach(function (f) {
    var item = f.i >= 0 ? D.items[f.i] : null, layer = shapeOf(f, style(f, item));
    if (f.i >= 0) bindItem(layer, f.i, f.p);
    else if (f.p) layer.bindPopup("<b>" + esc(f.k.replace("_", " ")) + "</b> " + esc(f.p.region || "") + " " +
                                  esc(f.p.flight || "") + " (" + esc(f.p.frames) + " frames)");
    R.entries.push({layer: layer, group: KIND_LAYER[f.k] || "centres", item: item, kind: f.k, geojson: !f.x});
  });
  D.photos.forEach(function (p) {
    var layer = L.imageOverlay(p.url, p.bounds, {opacity: 0.95, interactive: true});
    bindItem(layer, p.i);
    R.entries.push({layer: layer, group: "photos", item: D.items[p.i], kind: "photo", geojson: false});
  });
  D.references.forEach(function (r) {
    var layer = L.imageOverlay(r.url, r.bounds, {opacity: 1, interactive: false});
    R.entries.push({layer: layer, group: "references", item: null, kind: "reference", geojson: false});
  });

  // ---------------------------------------------------------------------------- filters
  var on = {status: {}, aligner: {}};
  function values(field) {
    var seen = {};
    D.items.forEach(function (it) { seen[it[field] || "–"] = (seen[it[field] || "–"] || 0) + 1; });
    return seen;
  }
  function filterBox(field, title) {
    var box = document.getElementById("filter-" + field), counts = values(field);
    box.appendChild(el("h3", {}, title));
    Object.keys(counts).sort().forEach(function (v) {
      on[field][v] = true;
      var label = el("label"), input = el("input", {type: "checkbox", "data-field": field, "data-value": v});
      input.checked = true;
      input.addEventListener("change", function () { on[field][v] = input.checked; apply(); });
      label.appendChild(input);
      if (field === "status") {
        var swatch = el("span", {"class": "swatch"});
        swatch.style.background = statusColour(v);
        label.appendChild(swatch);
      }
      label.appendChild(document.createTextNode(" " + v + " (" + counts[v] + ")"));
      box.appendChild(label);
    });
  }
  function visible(e) {
    return !e.item || (on.status[e.item.status || "–"] && on.aligner[e.item.aligner || "–"]);
  }
  function apply() {
    Object.keys(R.groups).forEach(function (g) { R.groups[g].clearLayers(); });
    R.drawn = {};
    R.geojsonDrawn = 0;
    R.entries.forEach(function (e) {
      if (!visible(e)) return;
      R.groups[e.group].addLayer(e.layer);
      R.drawn[e.kind] = (R.drawn[e.kind] || 0) + 1;
      if (e.geojson) R.geojsonDrawn += 1;
    });
  }
  filterBox("status", "Status");
  filterBox("aligner", "Deciding aligner");
  apply();

  var overlays = {};
  LAYERS.forEach(function (l) {
    var g = R.groups[l[0]];
    if (!R.entries.some(function (e) { return e.group === l[0]; })) return;
    overlays[l[1]] = g;
    if (D.hidden.indexOf(l[0]) < 0) g.addTo(map);
  });
  L.control.layers(null, overlays, {collapsed: false}).addTo(map);
  L.control.scale({imperial: false}).addTo(map);
  // The view: the placed items (footprints, photos, tracks) when there are any, else everything.
  function extent(groups) {
    var b = L.latLngBounds([]);
    R.entries.forEach(function (e) {
      if (!groups || groups.indexOf(e.group) >= 0) b.extend(e.layer.getBounds ? e.layer.getBounds() : e.layer.getLatLng());
    });
    return b;
  }
  var bounds = extent(["footprints", "photos", "gps", "track"]);
  map.fitBounds(bounds.isValid() ? bounds : extent(null), {padding: [20, 20]});

  // For checks: show only the named layer groups.
  R.show = function (names) {
    Object.keys(R.groups).forEach(function (g) {
      if (names.indexOf(g) >= 0) R.groups[g].addTo(map); else map.removeLayer(R.groups[g]);
    });
  };
  // For checks: only the entries of one kind for one item, the view fitted to them.
  R.isolate = function (kind, item) {
    var b = L.latLngBounds([]);
    Object.keys(R.groups).forEach(function (g) { R.groups[g].clearLayers(); R.groups[g].addTo(map); });
    R.entries.forEach(function (e) {
      if (e.kind !== kind || e.item !== D.items[item]) return;
      R.groups[e.group].addLayer(e.layer);
      b.extend(e.layer.getBounds ? e.layer.getBounds() : e.layer.getLatLng());
    });
    map.fitBounds(b, {padding: [80, 80], animate: false});
  };
  R.view = function () {
    var c = map.getCenter(), s = map.getSize(), r = document.getElementById("map").getBoundingClientRect();
    return {lat: c.lat, lon: c.lng, zoom: map.getZoom(), width: s.x, height: s.y, left: r.left, top: r.top};
  };
  finish();

  function finish() {
    requestAnimationFrame(function () {
      requestAnimationFrame(function () { R.readyMs = performance.now(); R.ready = true; });
    });
  }
})();
