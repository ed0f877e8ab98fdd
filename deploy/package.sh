#!/usr/bin/env bash
# Builds the Debian package of flowssc (binary, configs, shipped weights, demo frames, systemd
# unit, docs): `deploy/package.sh OUT_DIR [BINARY]` writes OUT_DIR/flowssc_VERSION_ARCH.deb.
# BINARY defaults to target/release/flowssc (`cargo build --release` first). Needs dpkg-deb
# and fakeroot-free `dpkg-deb --root-owner-group` (dpkg 1.19+). DEB_COMPRESSION=none|gzip|xz
# (default xz) picks the compressor. Install: `sudo apt install ./flowssc_*.deb`; then edit
# /etc/flowssc/pipeline.toml and `sudo systemctl enable --now flowssc` (docs/deployment.md).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
out=${1:?usage: deploy/package.sh OUT_DIR [BINARY]}
bin=${2:-$root/target/release/flowssc}
[ -x "$bin" ] || { echo "error: $bin: no flowssc binary (cargo build --release)" >&2; exit 1; }
version=$(sed -n 's/^version = "\(.*\)"/\1/p' "$root/Cargo.toml" | head -1)
arch=$(dpkg --print-architecture)
stage=$(mktemp -d)
trap 'rm -rf "$stage"' EXIT
share=$stage/usr/share/flowssc

install -Dm755 "$bin" "$stage/usr/bin/flowssc"
install -Dm644 "$root/deploy/systemd/flowssc.service" "$stage/lib/systemd/system/flowssc.service"
for f in "$root"/weights/*/*; do
    install -Dm644 "$f" "$share/weights/$(basename "$(dirname "$f")")/$(basename "$f")"
done
mkdir -p "$share/demo" && cp -r "$root/data/demo/." "$share/demo/"
for f in "$root"/config/models/*.toml; do install -Dm644 "$f" "$share/models/$(basename "$f")"; done
install -Dm644 "$root/config/pipeline.toml" "$share/pipeline.default.toml"
# The installed config: the bundled demo frames until a camera is configured.
install -d "$stage/etc/flowssc"
sed -e 's|^root = "data/demo"|root = "/usr/share/flowssc/demo"|' \
    "$root/config/pipeline.toml" > "$stage/etc/flowssc/pipeline.toml"
grep -q '^root = "/usr/share/flowssc/demo"' "$stage/etc/flowssc/pipeline.toml" \
    || { echo "error: config/pipeline.toml: source.root is not data/demo any more" >&2; exit 1; }
# The producer-fed layout (source.kind = "service"), its camera beside it.
install -Dm644 "$root/config/camera-demo.toml" "$share/camera-demo.toml"
sed -e 's|^root = "data/demo"|root = "/usr/share/flowssc/demo"|' \
    -e 's|^camera = "config/camera-demo.toml"|camera = "/usr/share/flowssc/camera-demo.toml"|' \
    "$root/config/pipeline-service.toml" > "$share/pipeline-service.toml"
grep -q '^camera = "/usr/share/flowssc/camera-demo.toml"' "$share/pipeline-service.toml" \
    || { echo "error: config/pipeline-service.toml: source.camera is not config/camera-demo.toml any more" >&2; exit 1; }
for doc in README.md docs/deployment.md docs/pipeline.md weights/edge/MODEL_CARD.md; do
    install -Dm644 "$root/$doc" "$stage/usr/share/doc/flowssc/$(basename "$doc")"
done

install -d "$stage/DEBIAN"
size=$(du -sk "$stage" | cut -f1)
cat > "$stage/DEBIAN/control" <<CONTROL
Package: flowssc
Version: $version
Architecture: $arch
Maintainer: flowssc developers <flowssc@example.invalid>
Installed-Size: $size
Depends: libc6
Section: science
Priority: optional
Description: FlowSSC semantic scene completion on CPUs
 A camera frame in, a 256x256x32 semantic voxel grid out: four stage processes
 under a supervisor, exchanging tensors over iceoryx2 shared memory. Ships the
 trained edge weights, the demo frames and a systemd unit (Type=notify).
CONTROL
echo /etc/flowssc/pipeline.toml > "$stage/DEBIAN/conffiles"
# The service user, declared for systemd-sysusers (which also serves installs into another root).
install -Dm644 /dev/stdin "$stage/usr/lib/sysusers.d/flowssc.conf" <<'SYSUSERS'
# The flowssc pipeline's service user (deploy/systemd/flowssc.service: User=flowssc).
u flowssc - "FlowSSC pipeline" /var/lib/flowssc
SYSUSERS
# Maintainer scripts: DPKG_ROOT is set when dpkg installs into another root (`dpkg --root=R
# --force-script-chrootless`, e.g. an image build): then they act on that root, never the host.
cat > "$stage/DEBIAN/postinst" <<'POSTINST'
#!/bin/sh
set -e
if [ "$1" = configure ]; then
    if command -v systemd-sysusers >/dev/null 2>&1; then
        systemd-sysusers --root="${DPKG_ROOT:-/}" flowssc.conf
    elif [ -z "${DPKG_ROOT:-}" ] && ! getent passwd flowssc >/dev/null; then
        adduser --system --group --no-create-home --home /var/lib/flowssc flowssc >/dev/null
    fi
    if [ -z "${DPKG_ROOT:-}" ] && [ -d /run/systemd/system ]; then
        systemctl daemon-reload || true
    fi
fi
POSTINST
cat > "$stage/DEBIAN/postrm" <<'POSTRM'
#!/bin/sh
set -e
if [ -z "${DPKG_ROOT:-}" ] && [ -d /run/systemd/system ]; then
    systemctl daemon-reload || true
fi
POSTRM
chmod 755 "$stage/DEBIAN/postinst" "$stage/DEBIAN/postrm"
mkdir -p "$out"
deb="$out/flowssc_${version}_${arch}.deb"
dpkg-deb --root-owner-group -Z"${DEB_COMPRESSION:-xz}" --build "$stage" "$deb" >/dev/null
echo "$deb"
