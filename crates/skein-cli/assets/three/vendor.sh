#!/usr/bin/env bash
# Re-fetches three.js from the npm registry, checks its integrity and compares (or, with
# --update, replaces) the vendored files.
set -euo pipefail
cd "$(dirname "$0")"
version=0.169.0
integrity='sha512-Ed906MA3dR4TS5riErd4QBsRGPcx+HBDX2O5yYE5GqJeFQTPU+M56Va/f/Oph9X7uZo3W3o4l2ZhBZ6f6qUv0w=='
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
(cd "$tmp" && npm pack -q "three@$version" >/dev/null)
got="sha512-$(openssl dgst -sha512 -binary "$tmp/three-$version.tgz" | base64 -w0)"
[ "$got" = "$integrity" ] || { echo "integrity mismatch: $got" >&2; exit 1; }
tar xzf "$tmp/three-$version.tgz" -C "$tmp"
for pair in build/three.module.min.js:three.module.min.js examples/jsm/controls/OrbitControls.js:OrbitControls.js LICENSE:LICENSE; do
  src="$tmp/package/${pair%%:*}" dst="${pair##*:}"
  if [ "${1:-}" = --update ]; then cp "$src" "$dst"; else cmp "$src" "$dst"; fi
done
echo "three@$version: vendored files match the registry's"
