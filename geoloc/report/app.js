// geoloc report: draws the run embedded in #geoloc-data with Leaflet (inlined above this script).
// window.geolocReport exposes what was drawn (for checks in a browser) and is ready once the map is drawn.
(function () {
  "use strict";
  var D = JSON.parse(document.getElementById("geoloc-data").textContent);
  var R = window.geolocReport = {ready: false, drawn: {}, geojsonDrawn: 0, groups: {}, map: null};

  var STATUS_COLOURS = {localized: "#1a9850", weak: "#f98e09", not_localized: "#d73027"};
  var OTHER_STATUS = "#7b3294";
  var LAYERS = [["references", "Reference tiles"], ["photos", "Placed photos"], ["footprints", "Footprints"],
                ["uncertainty", "Uncertainty ellipses"], ["centres", "View centres"],
                ["truth", "Ground-truth centres"], ["gps", "GPS prior track"], ["track", "Localized track"],
                ["smoothed_track", "Smoothed track"], ["smoothed", "Smoothed centres"],
                ["cand_ok", "Candidates accepted"], ["cand_rej", "Candidates rejected"]];
  var KIND_LAYER = {footprint: "footprints", uncertainty: "uncertainty", centre: "centres",
                    truth: "truth", trajectory: "gps",
                    localized_track: "track", candidate_accepted: "cand_ok", candidate_rejected: "cand_rej",
                    smoothed: "smoothed", smoothed_track: "smoothed_track"};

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

  var drapes = D.drapes || [], MATCHES = {};
  (D.matches || []).forEach(function (m) { MATCHES[m.i] = m; });
  var hasMap = D.features.length || D.photos.length || D.references.length || drapes.length;
  if (!hasMap) {
    document.getElementById("map-area").style.display = "none";
    finish();
    return;
  }

  // ---------------------------------------------------------------------------- items and features
  var N = D.items.id.length;
  function item(i) {  // one item's values by column name
    var it = {};
    Object.keys(D.items).forEach(function (c) { it[c] = D.items[c][i]; });
    return it;
  }
  var map = R.map = L.map("map", {preferCanvas: true, zoomSnap: 0.25});
  if (D.tiles) L.tileLayer(D.tiles, {maxZoom: 22}).addTo(map);

  function itemPopup(i, extra) {
    var it = item(i), rows = [["id", it.id], ["status", it.status], ["reason", it.reason || "–"],
                              ["aligner", it.aligner || "–"], ["inliers", it.inliers === null ? "–" : it.inliers],
                              ["pair confidence", num(it.pair_confidence, 3)],
                              ["uncertainty (m, 95 %)", num(it.uncertainty_m, 1)],
                              ["centre error (m)", num(it.error_m, 1)]];
    if (it.p_correct !== null && it.p_correct !== undefined) rows.push(["p_correct", num(it.p_correct, 3)]);
    if (it.placed_by) {
      rows.push(["smoothed (m, 95 %)", num(it.smoothed_radius_m, 1)], ["placed by", it.placed_by]);
    }
    if (extra && extra.rank !== undefined) {
      rows.push(["candidate rank", extra.rank], ["candidate status", extra.status],
                ["candidate reason", extra.reason || "–"], ["candidate inliers", extra.inliers],
                ["candidate pair confidence", num(extra.pair_confidence, 3)]);
    }
    var view = MATCHES[i], link = view ? "<a class='match-link' href='" + esc(view.href) + "' target='_blank'>" +
      (view.rejected ? "best attempt, rejected (" : "match view (") + esc(view.inliers) + " inliers)</a>" : "";
    return "<table class='popup'>" + rows.map(function (r) {
      return "<tr><th>" + esc(r[0]) + "</th><td>" + esc(r[1]) + "</td></tr>";
    }).join("") + "</table>" + link;
  }
  R.itemPopup = itemPopup;
  function style(kind, i) {
    var colour = i >= 0 ? statusColour(D.items.status[i]) : "#2c7fb8";
    switch (kind) {
      case "footprint": return {color: colour, weight: 2, fill: true, fillOpacity: 0.08};
      case "uncertainty": return {color: colour, weight: 1, dashArray: [4, 3], fill: true, fillOpacity: 0.15};
      case "trajectory": return {color: "#555", weight: 2, dashArray: [6, 4]};
      case "localized_track": return {color: "#08519c", weight: 2};
      case "smoothed_track": return {color: "#e7298a", weight: 3};
      case "smoothed":
        return {radius: 3, color: "#e7298a", weight: 1, fill: true, fillColor: "#e7298a", fillOpacity: 0.9};
      case "candidate_accepted": return {color: "#2166ac", weight: 2, fill: true, fillOpacity: 0.04};
      case "candidate_rejected":
        return {color: "#969696", weight: 1, dashArray: [3, 4], fill: true, fillOpacity: 0.02};
      case "truth":
        return {radius: 5, color: "#000", weight: 2, fill: true, fillColor: "#fff", fillOpacity: 1};
      default: return {radius: 4, color: colour, weight: 1, fill: true, fillColor: colour, fillOpacity: 0.9};
    }
  }

  // Web Mercator at zoom 0 (0–256 px), as Leaflet's EPSG:3857 projects: a feature is projected once, and drawn
  // at any zoom by a scale and the map's pixel origin.
  var MAX_LAT = 85.0511287798;
  function worldX(lon) { return (lon / 360 + 0.5) * 256; }
  function worldY(lat) {
    var s = Math.sin(Math.max(-MAX_LAT, Math.min(MAX_LAT, lat)) * Math.PI / 180);
    return (0.5 - Math.log((1 + s) / (1 - s)) / (4 * Math.PI)) * 256;
  }
  // A flat delta-coded line or ring (integer millionths of a degree) as world coordinates [x0, y0, x1, y1, …].
  function decodeLine(flat) {
    var out = new Float64Array(flat.length), lon = 0, lat = 0;
    for (var j = 0; j < flat.length; j += 2) {
      lon += flat[j];
      lat += flat[j + 1];
      out[j] = worldX(lon * 1e-6);
      out[j + 1] = worldY(lat * 1e-6);
    }
    return out;
  }
  // A geometry as parts, each a list of lines: a polygon's rings, one line of a (multi)line, a point's position.
  function decode(type, coords) {
    switch (type) {
      case "Point": case "LineString": return [[decodeLine(coords)]];
      case "MultiLineString": return coords.map(function (c) { return [decodeLine(c)]; });
      case "Polygon": return [coords.map(decodeLine)];
      case "MultiPolygon": return coords.map(function (p) { return p.map(decodeLine); });
      default: throw new Error("unsupported geometry " + type);
    }
  }
  function segmentDist2(px, py, x0, y0, x1, y1) {
    var dx = x1 - x0, dy = y1 - y0, t = dx || dy ? ((px - x0) * dx + (py - y0) * dy) / (dx * dx + dy * dy) : 0;
    t = Math.max(0, Math.min(1, t));
    dx = x0 + t * dx - px;
    dy = y0 + t * dy - py;
    return dx * dx + dy * dy;
  }

  // Features per canvas path: the software rasterizer fills and strokes a few hundred shapes at a time much
  // faster than thousands in one path, or one at a time.
  var PATH_FEATURES = 200;
  // Outlines of shapes this small on screen (px) are drawn 1 px wide: the rasterizer's hairlines, several times
  // faster than wider strokes, and what a run's overview needs.
  var THIN_BELOW_PX = 12;
  var on = {status: {}, aligner: {}}, itemOn = new Uint8Array(N), only = null;
  function visible(kind, i) {
    if (only) return kind === only.kind && i === only.item;
    return i < 0 || itemOn[i] === 1;
  }

  // One map layer for all the features of a group, drawn by the map's canvas renderer and hit-tested on its
  // clicks: no layer, element, popup or handler per feature. Features: {kind, item, bounds (world), …}.
  var Drawn = L.Path.extend({
    _decode: function () {
      if (this._features) return;
      this._features = this._build();
      var w = this._world = L.bounds([]);
      this._features.forEach(function (f) { w.extend(f.bounds.min).extend(f.bounds.max); });
    },
    getBounds: function () {
      this._decode();
      return this._features.length ? L.latLngBounds(map.unproject(this._world.min, 0),
                                                    map.unproject(this._world.max, 0)) : L.latLngBounds([]);
    },
    featureBounds: function (f) { return L.latLngBounds(map.unproject(f.bounds.min, 0), map.unproject(f.bounds.max, 0)); },
    featuresOf: function (kind, i) {
      this._decode();
      return this._features.filter(function (f) { return f.kind === kind && f.item === i; });
    },
    _project: function () {
      this._decode();
      this._scale = map.options.crs.scale(map.getZoom()) / 256;
      this._origin = map.getPixelOrigin();
      var w = this._world, s = this._scale, o = this._origin, pad = 8;
      this._pxBounds = this._features.length ? L.bounds([w.min.x * s - o.x - pad, w.min.y * s - o.y - pad],
                                                        [w.max.x * s - o.x + pad, w.max.y * s - o.y + pad]) : null;
    },
    _update: function () {},
    // Whether world bounds b, padded by pad px, meet the canvas.
    _inView: function (b, pad) {
      var view = this._renderer._bounds, s = this._scale, ox = this._origin.x, oy = this._origin.y;
      return b.max.x * s - ox >= view.min.x - pad && b.min.x * s - ox <= view.max.x + pad &&
             b.max.y * s - oy >= view.min.y - pad && b.min.y * s - oy <= view.max.y + pad;
    }
  });

  // The vector features (D.features) of a group, painted in a few paths per style.
  var Vectors = Drawn.extend({
    initialize: function () { this._sources = []; },
    add: function (src) { this._sources.push(src); },
    each: function (fn) {  // fn(kind, item, from the GeoJSON) per feature, without decoding them
      this._sources.forEach(function (src) { src.items.forEach(function (i) { fn(src.kind, i, src.geojson); }); });
    },
    _build: function () {
      var buckets = {}, list = this._buckets = [], features = [];
      this._sources.forEach(function (src) {
        src.items.forEach(function (i, j) {
          var parts = decode(src.type, src.coords[j]), x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
          parts.forEach(function (p) {
            p.forEach(function (line) {
              for (var k = 0; k < line.length; k += 2) {
                x0 = Math.min(x0, line[k]);
                x1 = Math.max(x1, line[k]);
                y0 = Math.min(y0, line[k + 1]);
                y1 = Math.max(y1, line[k + 1]);
              }
            });
          });
          var key = src.kind + (i >= 0 ? statusColour(D.items.status[i]) : ""), f = {
            kind: src.kind, item: i, props: src.props ? src.props[j] : null, parts: parts,
            bounds: L.bounds([x0, y0], [x1, y1]), point: src.type === "Point",
            closed: src.type === "Polygon" || src.type === "MultiPolygon"};
          if (!buckets[key]) list.push(buckets[key] = {style: style(src.kind, i), features: []});
          buckets[key].features.push(f);
          features.push(f);
        });
      });
      list.forEach(function (bucket) {  // the typical size of its features (world units; 0 for points)
        var sizes = bucket.features.map(function (f) {
          return Math.max(f.bounds.max.x - f.bounds.min.x, f.bounds.max.y - f.bounds.min.y);
        }).sort(function (a, b) { return a - b; });
        bucket.size = sizes[sizes.length >> 1];
      });
      return features;
    },
    _updatePath: function () {
      var r = this._renderer;
      if (!r._drawing || !this._features.length) return;
      var ctx = r._ctx, s = this._scale, ox = this._origin.x, oy = this._origin.y, self = this;
      this._buckets.forEach(function (bucket) {
        var st = bucket.style, pad = (st.radius || 0) + st.weight, n = 0,
            width = st.radius || bucket.size * s >= THIN_BELOW_PX ? st.weight : Math.min(1, st.weight);
        function paint() {  // polygons come with one winding, so overlapping ones fill once
          if (st.fill) {
            ctx.globalAlpha = st.fillOpacity;
            ctx.fillStyle = st.fillColor || st.color;
            ctx.fill("nonzero");
          }
          ctx.setLineDash(st.dashArray || []);
          ctx.globalAlpha = 1;
          ctx.lineWidth = width;
          ctx.strokeStyle = st.color;
          ctx.lineCap = ctx.lineJoin = "round";
          ctx.stroke();
          ctx.beginPath();
          n = 0;
        }
        ctx.beginPath();
        bucket.features.forEach(function (f) {
          if (!visible(f.kind, f.item) || !self._inView(f.bounds, pad)) return;
          f.parts.forEach(function (rings) {
            rings.forEach(function (line) {
              var x = line[0] * s - ox, y = line[1] * s - oy;
              if (f.point) {
                ctx.moveTo(x + st.radius, y);
                ctx.arc(x, y, st.radius, 0, 2 * Math.PI);
                return;
              }
              ctx.moveTo(x, y);
              for (var k = 2; k < line.length; k += 2) ctx.lineTo(line[k] * s - ox, line[k + 1] * s - oy);
              if (f.closed) ctx.closePath();
            });
          });
          if (++n === PATH_FEATURES) paint();
        });
        if (n) paint();
      });
    },
    // The topmost shown feature with something to show under a layer point (kept as this.hit).
    _containsPoint: function (p) {
      var s = this._scale, x = (p.x + this._origin.x) / s, y = (p.y + this._origin.y) / s, buckets = this._buckets;
      for (var bi = buckets.length - 1; bi >= 0; bi--) {
        var st = buckets[bi].style, fs = buckets[bi].features, tol = ((st.radius || 0) + st.weight / 2 + 1) / s;
        for (var fi = fs.length - 1; fi >= 0; fi--) {
          var f = fs[fi], b = f.bounds;
          if ((f.item < 0 && !f.props) || x < b.min.x - tol || x > b.max.x + tol || y < b.min.y - tol ||
              y > b.max.y + tol || !visible(f.kind, f.item)) continue;
          if (f.point || this._hits(f, x, y, tol)) {
            this.hit = f;
            return true;
          }
        }
      }
      return false;
    },
    _hits: function (f, x, y, tol) {
      for (var pi = 0; pi < f.parts.length; pi++) {
        var inside = false, rings = f.parts[pi];
        for (var ri = 0; ri < rings.length; ri++) {
          var line = rings[ri], n = line.length;
          for (var k = 0; k + 2 < n + (f.closed ? 2 : 0); k += 2) {
            var x0 = line[k], y0 = line[k + 1], x1 = line[(k + 2) % n], y1 = line[(k + 3) % n];
            if (segmentDist2(x, y, x0, y0, x1, y1) <= tol * tol) return true;
            if (f.closed && (y0 > y) !== (y1 > y) && x < (x1 - x0) * (y - y0) / (y1 - y0) + x0) inside = !inside;
          }
        }
        if (inside) return true;
      }
      return false;
    }
  });

  // Quicklooks (D.photos, D.references) drawn on the same canvas, below the vectors as their layers come first.
  var Pictures = Drawn.extend({
    initialize: function (kind, list, opacity, interactive, renderer) {
      L.setOptions(this, {interactive: interactive, renderer: renderer});
      this._kind = kind;
      this._list = list;
      this._opacity = opacity;
      this._images = list.map(function (p) {
        var img = new Image();
        img.src = p.url;
        return img;
      });
      this.loaded = Promise.all(this._images.map(function (img) {
        return img.decode().catch(function () { console.error("a " + kind + " quicklook cannot be decoded"); });
      }));
      this.loaded.then(function () { if (this._incomplete) this.redraw(); }.bind(this));
    },
    each: function (fn) { this._list.forEach(function (p) { fn(this._kind, p.i === undefined ? -1 : p.i, false); }, this); },
    _build: function () {
      return this._list.map(function (p, j) {  // bounds: [[south, west], [north, east]]
        return {kind: this._kind, item: p.i === undefined ? -1 : p.i, image: this._images[j], props: null,
                bounds: L.bounds([worldX(p.bounds[0][1]), worldY(p.bounds[1][0])],
                                 [worldX(p.bounds[1][1]), worldY(p.bounds[0][0])])};
      }, this);
    },
    _updatePath: function () {
      var r = this._renderer, s = this._scale, ox = this._origin.x, oy = this._origin.y;
      if (!r._drawing) return;
      r._ctx.globalAlpha = this._opacity;
      this._features.forEach(function (f) {
        var b = f.bounds;
        if (!visible(f.kind, f.item) || !this._inView(b, 0)) return;
        if (!f.image.complete) {  // drawn again once decoded
          this._incomplete = true;
          return;
        }
        r._ctx.drawImage(f.image, b.min.x * s - ox, b.min.y * s - oy, (b.max.x - b.min.x) * s, (b.max.y - b.min.y) * s);
      }, this);
      r._ctx.globalAlpha = 1;
    },
    _containsPoint: function (p) {
      var s = this._scale, x = (p.x + this._origin.x) / s, y = (p.y + this._origin.y) / s;
      for (var j = this._features.length - 1; j >= 0; j--) {
        var f = this._features[j], b = f.bounds;
        if (f.item >= 0 && visible(f.kind, f.item) && x >= b.min.x && x <= b.max.x && y >= b.min.y && y <= b.max.y) {
          this.hit = f;
          return true;
        }
      }
      return false;
    }
  });

  LAYERS.forEach(function (l) { R.groups[l[0]] = new Vectors(); });
  D.features.forEach(function (src) { R.groups[KIND_LAYER[src.kind] || "centres"].add(src); });
  R.groups.photos = new Pictures("photo", D.photos, 0.95, true);
  // Panes, bottom up: reference tiles (their own canvas), draped photos, then the vectors and quicklooks.
  map.createPane("tiles").style.zIndex = 300;
  map.createPane("drapes").style.zIndex = 350;
  R.groups.references = new Pictures("reference", D.references, 1, false, L.canvas({pane: "tiles"}));
  var popup = L.popup({maxWidth: 360});
  function zoomTo(bounds) {
    if (bounds.getNorthEast().equals(bounds.getSouthWest())) {
      map.setView(bounds.getCenter(), Math.max(map.getZoom(), 15));
    } else {
      map.fitBounds(bounds, {maxZoom: 19, padding: [40, 40]});
    }
  }
  Object.keys(R.groups).forEach(function (g) {
    var group = R.groups[g];
    group.on("click", function (e) {
      var f = group.hit, bounds = group.featureBounds(f);
      if (f.item >= 0) {
        zoomTo(bounds);
        popup.setLatLng(bounds.getCenter()).setContent(itemPopup(f.item, f.props)).openOn(map);
      } else {
        popup.setLatLng(e.latlng).setContent("<b>" + esc(f.kind.replace("_", " ")) + "</b> " + esc(f.props.region || "") +
                                             " " + esc(f.props.flight || "") + " (" + esc(f.props.frames) + " frames)")
          .openOn(map);
      }
    });
  });
  function size(g) {
    var n = 0;
    R.groups[g].each(function () { n++; });
    return n;
  }

  // ---------------------------------------------------------------------------- filters
  function values(field) {
    var seen = {};
    D.items[field].forEach(function (v) { seen[v || "–"] = (seen[v || "–"] || 0) + 1; });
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
  // Which items pass the filters (or the isolated one); the counts drawn per kind; the layers redrawn.
  function apply() {
    for (var i = 0; i < N; i++) {
      itemOn[i] = on.status[D.items.status[i] || "–"] && on.aligner[D.items.aligner[i] || "–"] ? 1 : 0;
    }
    R.drawn = {};
    R.geojsonDrawn = 0;
    Object.keys(R.groups).forEach(function (g) {
      R.groups[g].each(function (kind, i, geojson) {
        if (!visible(kind, i)) return;
        R.drawn[kind] = (R.drawn[kind] || 0) + 1;
        if (geojson) R.geojsonDrawn += 1;
      });
      R.groups[g].redraw();
    });
  }
  filterBox("status", "Status");
  filterBox("aligner", "Deciding aligner");
  apply();

  // The view: the placed items (footprints, photos, tracks) when there are any, else everything. Set before the
  // layers come, so that the canvas is drawn once, on the next frame.
  function extent(groups) {
    var b = L.latLngBounds([]);
    groups.forEach(function (g) { if (size(g)) b.extend(R.groups[g].getBounds()); });
    return b;
  }
  var bounds = extent(["footprints", "photos", "gps", "track"]);
  map.fitBounds(bounds.isValid() ? bounds : extent(Object.keys(R.groups)), {padding: [20, 20]});
  var overlays = {};
  LAYERS.forEach(function (l) {
    if (!size(l[0])) return;
    overlays[l[1]] = R.groups[l[0]];
    if (D.hidden.indexOf(l[0]) < 0) R.groups[l[0]].addTo(map);
  });
  // Draped photos: one Leaflet image overlay per placed photo (below the vectors), an opacity slider, a toggle.
  var opacity = 0.85;
  R.drapes = L.layerGroup(drapes.map(function (d) {
    var layer = L.imageOverlay(d.url, [[d.bounds[0][0], d.bounds[0][1]], [d.bounds[1][0], d.bounds[1][1]]],
                               {className: "photo-overlay", opacity: opacity, pane: "drapes", interactive: false});
    layer.item = d.i;
    return layer;
  }));
  R.drapesLoaded = Promise.all(R.drapes.getLayers().map(function (layer) {
    return new Promise(function (resolve) {
      layer.once("load", resolve);
      layer.once("error", function () { console.error("a draped photo cannot be decoded"); resolve(); });
    });
  }));
  if (drapes.length) {
    var box = el("div", {id: "drape-controls"}), toggle = el("input", {type: "checkbox", id: "drape-toggle"}),
        slider = el("input", {type: "range", id: "drape-opacity", min: "0", max: "100", value: String(opacity * 100)}),
        label = el("label");
    toggle.checked = true;
    box.appendChild(el("h3", {}, "Draped photos (" + drapes.length + ")"));
    label.appendChild(toggle);
    label.appendChild(document.createTextNode(" show"));
    box.appendChild(label);
    box.appendChild(el("label", {"for": "drape-opacity"}, "opacity"));
    box.appendChild(slider);
    document.getElementById("panel").insertBefore(box, document.getElementById("panel").firstChild);
    toggle.addEventListener("change", function () {
      if (toggle.checked) R.drapes.addTo(map); else map.removeLayer(R.drapes);
    });
    slider.addEventListener("input", function () {
      opacity = slider.value / 100;
      R.drapes.eachLayer(function (layer) { layer.setOpacity(opacity); });
    });
    R.drapes.addTo(map);
    overlays["Draped photos"] = R.drapes;
  }
  L.control.layers(null, overlays, {collapsed: false}).addTo(map);
  L.control.scale({imperial: false}).addTo(map);

  // For checks: show only the named layer groups (filters as set in the panel).
  R.show = function (names) {
    only = null;
    apply();
    Object.keys(R.groups).forEach(function (g) {
      if (names.indexOf(g) >= 0) R.groups[g].addTo(map); else map.removeLayer(R.groups[g]);
    });
    if (names.indexOf("drapes") >= 0 || names.length === Object.keys(R.groups).length) R.drapes.addTo(map);
    else map.removeLayer(R.drapes);
  };
  // For checks: only the features of one kind ("photo" for a placed photo) for one item, the view fitted to them.
  R.isolate = function (kind, i) {
    var b = L.latLngBounds([]);
    only = {kind: kind, item: i};
    apply();
    map.removeLayer(R.drapes);
    Object.keys(R.groups).forEach(function (g) {
      var group = R.groups[g].addTo(map);
      group.featuresOf(kind, i).forEach(function (f) { b.extend(group.featureBounds(f)); });
    });
    map.fitBounds(b, {padding: [80, 80], animate: false});
  };
  // For checks: how many features and quicklooks the map shows now (their layer on, filters applied).
  R.onMap = function () {
    var n = 0;
    Object.keys(R.groups).forEach(function (g) {
      if (map.hasLayer(R.groups[g])) R.groups[g].each(function (kind, i) { n += visible(kind, i) ? 1 : 0; });
    });
    return n;
  };
  R.view = function () {
    var c = map.getCenter(), s = map.getSize(), r = document.getElementById("map").getBoundingClientRect();
    return {lat: c.lat, lon: c.lng, zoom: map.getZoom(), width: s.x, height: s.y, left: r.left, top: r.top};
  };
  finish(Promise.all([R.groups.photos.loaded, R.groups.references.loaded, R.drapesLoaded]));

  // Ready once the quicklooks are decoded and drawn, two frames later (painted).
  function finish(loaded) {
    (loaded || Promise.resolve()).then(function () {
      requestAnimationFrame(function () {
        requestAnimationFrame(function () { R.readyMs = performance.now(); R.ready = true; });
      });
    });
  }
})();
