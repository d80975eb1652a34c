#!/usr/bin/env bash
# Re-fetch the Leaflet files that geoloc/report inlines into every report.html: the pinned npm package,
# checked against its known tarball digest, unpacked into geoloc/report/vendor/leaflet/ (dist js/css, the
# layer-switcher and marker images, LICENSE). Needs npm and the npm registry.
set -euo pipefail
VERSION=1.9.4
SHA256=84c65a256e50657896f54c33bd857b6849ebe94c817803be818bf32a3dde0b77
DEST="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)/geoloc/report/vendor/leaflet"
WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT
(cd "$WORK" && npm pack --silent "leaflet@$VERSION" >/dev/null)
echo "$SHA256  $WORK/leaflet-$VERSION.tgz" | sha256sum --check --quiet
tar -xzf "$WORK/leaflet-$VERSION.tgz" -C "$WORK"
rm -rf "$DEST"
mkdir -p "$DEST/images"
cp "$WORK/package/dist/leaflet.js" "$WORK/package/dist/leaflet.css" "$WORK/package/LICENSE" "$DEST/"
cp "$WORK/package/dist/images/"*.png "$DEST/images/"
printf '{"package": "leaflet", "version": "%s", "tarball_sha256": "%s"}\n' "$VERSION" "$SHA256" > "$DEST/leaflet.json"
echo "leaflet $VERSION -> $DEST"
