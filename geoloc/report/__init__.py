"""The interactive map report of a run: one offline HTML page (``OUT/report.html``) drawn with an inlined,
pinned Leaflet — footprints, centres and uncertainty, tracks, candidates, placed photos over the reference
tiles, filters, and the run's own tables (data_specs/report.md)."""
