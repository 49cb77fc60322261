#!/usr/bin/env bash
# Build bopah's container image with podman where no image registry can be reached: the base is
# made locally with debootstrap, and the binary is built on the host.
#
#   scripts/podman-image.sh [TAG]      default TAG: localhost/bopah:latest
#
# Steps:
#  1. podman and debootstrap (Debian's packages, installed when missing and run as root);
#  2. a base image localhost/bopah-base:bookworm, made once: `debootstrap --variant=minbase
#     bookworm` with ca-certificates and fonts-dejavu-core, the user bopah (uid 10001) and /data
#     owned by it, imported with `tar -c . | podman import -`;
#  3. `cargo build --release` on the host (the base is Debian 12, so the host's glibc must not be
#     newer than 2.36: build on Debian 12 or older);
#  4. `podman build -f docker/Dockerfile` with BUILD=prebuilt (the host's binary) and
#     RUNTIME=prepared (the local base). Neither stage has a RUN step, so no container is run
#     during the build.
# It checks that the image holds the binary just built, set to run as uid 10001, and that the
# binary runs on the image's libraries (chroot into the mounted image). It does not run a container:
# on a machine whose cgroup layout crun refuses ("cgroups in hybrid mode not supported"),
# `podman run` fails, so the run check is left to a machine that can run containers (then:
# `podman run --rm -p 8080:8080 TAG`, or docker/compose.yaml with `podman compose`).
set -euo pipefail
cd "$(dirname "$0")/.."
tag=${1:-localhost/bopah:latest}
base=localhost/bopah-base:bookworm
mirror=${BOPAH_DEBIAN_MIRROR:-http://deb.debian.org/debian}

missing=()
command -v podman >/dev/null || missing+=(podman)
command -v debootstrap >/dev/null || missing+=(debootstrap)
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get update -qq && apt-get install -y -qq "${missing[@]}" >/dev/null
  else
    echo "podman-image: install ${missing[*]} (Debian: apt-get install ${missing[*]})" >&2
    exit 1
  fi
fi

if ! podman image exists "$base"; then
  [ "$(id -u)" = 0 ] || { echo "podman-image: debootstrap needs root to make the base image" >&2; exit 1; }
  rootfs=$(mktemp -d /tmp/bopah-rootfs.XXXXXX)
  trap 'rm -rf "$rootfs"' EXIT
  echo "podman-image: debootstrap bookworm into $rootfs (a few minutes)"
  debootstrap --variant=minbase --include=ca-certificates,fonts-dejavu-core bookworm "$rootfs" "$mirror" >/dev/null
  chroot "$rootfs" useradd --system --uid 10001 --home /data bopah
  mkdir -p "$rootfs/data"
  chown 10001 "$rootfs/data"
  rm -rf "$rootfs"/var/lib/apt/lists/* "$rootfs"/var/cache/apt/*.bin
  tar -C "$rootfs" -c . | podman import -q - "$base" >/dev/null
  echo "podman-image: base image $base made"
fi

host_glibc=$(ldd --version | head -1 | grep -oE '[0-9]+\.[0-9]+$' || echo unknown)
if [ "$host_glibc" != unknown ] && [ "$(printf '%s\n2.36\n' "$host_glibc" | sort -V | tail -1)" != 2.36 ]; then
  echo "podman-image: this host's glibc $host_glibc is newer than Debian 12's 2.36; its binary may not run in the image" >&2
fi
cargo build --release --bin bopah

# A build context with the binary alone (.dockerignore keeps target/ out of the repository's).
context=$(mktemp -d /tmp/bopah-context.XXXXXX)
trap 'rm -rf "$context" ${rootfs:+"$rootfs"}' EXIT
cp target/release/bopah "$context/bopah"
podman build -q -f docker/Dockerfile \
  --build-arg BUILD=prebuilt --build-arg BOPAH_BINARY=bopah \
  --build-arg RUNTIME=prepared --build-arg BASE="$base" \
  -t "$tag" "$context" >/dev/null

user=$(podman image inspect --format '{{.Config.User}}' "$tag")
entry=$(podman image inspect --format '{{json .Config.Entrypoint}}' "$tag")
[ "$user" = 10001 ] || { echo "podman-image: image user is '$user', not 10001" >&2; exit 1; }
# The binary in the image is the one just built (compared by checksum, from the image's files).
mounted=$(podman image mount "$tag")
in_image=$(sha256sum "$mounted/usr/local/bin/bopah" | cut -d' ' -f1)
# It runs on the image's own libraries, as uid 10001 (a chroot into the read-only image, where
# no container can be started).
version=$(chroot --userspec=10001:10001 "$mounted" /usr/local/bin/bopah --version) || {
  podman image unmount "$tag" >/dev/null
  echo "podman-image: the binary does not run on the image's libraries" >&2
  exit 1
}
podman image unmount "$tag" >/dev/null
built=$(sha256sum target/release/bopah | cut -d' ' -f1)
[ "$in_image" = "$built" ] || { echo "podman-image: the image's binary differs from target/release/bopah" >&2; exit 1; }
echo "podman-image: $tag built ($version as user $user, entrypoint $entry, binary sha256 ${built:0:16}...)"
