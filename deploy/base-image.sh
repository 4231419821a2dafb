#!/bin/sh
# The image deploy/Dockerfile builds on where no image registry is reachable: Debian bookworm from its
# apt mirror (debootstrap, minbase) with Python and the shared libraries the wheels need, then
# `docker import`. Kept between runs: rebuilt only when its content key (this script, the package
# list, the host's extra CA certificates) changes. Run as root. Prints the image's tag.
#   deploy/base-image.sh [TAG]        (default upaa-base:bookworm; then BASE_IMAGE=TAG for the build)
set -eu
TAG=${1:-upaa-base:bookworm}
SUITE=bookworm
MIRROR=${UPAA_DEBIAN_MIRROR:-http://deb.debian.org/debian}
# python3-venv: Debian's python3 refuses system-wide pip installs, the Dockerfile makes a venv.
# libgomp1, libquadmath0: pinocchio's wheels link them and no Python package brings them.
PACKAGES=python3,python3-venv,ca-certificates,libgomp1,libquadmath0
# A host behind a TLS-inspecting proxy trusts extra CAs; pip inside the build must trust them too.
EXTRA_CA=/usr/local/share/ca-certificates

KEY=$( { cat "$0"; echo "$SUITE $MIRROR $PACKAGES"; cat "$EXTRA_CA"/*.crt 2>/dev/null || true; } \
       | sha256sum | cut -c1-16)
if [ "$(docker image inspect -f '{{index .Config.Labels "upaa.base.key"}}' "$TAG" 2>/dev/null)" = "$KEY" ]; then
    echo "$TAG"  # cached: same key
    exit 0
fi
ROOT=$(mktemp -d /var/tmp/upaa-base.XXXXXX)
trap 'rm -rf "$ROOT"' EXIT
debootstrap --variant=minbase --include="$PACKAGES" "$SUITE" "$ROOT" "$MIRROR" >&2
if ls "$EXTRA_CA"/*.crt >/dev/null 2>&1; then
    cp "$EXTRA_CA"/*.crt "$ROOT$EXTRA_CA"/
    chroot "$ROOT" update-ca-certificates >&2
fi
rm -rf "$ROOT"/var/cache/apt/archives/*.deb "$ROOT"/var/lib/apt/lists/* "$ROOT"/usr/share/doc/* \
       "$ROOT"/usr/share/man/* "$ROOT"/usr/share/locale/*
tar -C "$ROOT" -c . | docker import \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'ENV LANG=C.UTF-8' \
    --change "LABEL upaa.base.key=$KEY" \
    --change 'CMD ["/bin/sh"]' - "$TAG" >&2
echo "$TAG"
