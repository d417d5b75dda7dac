#!/usr/bin/env bash
# Makes sure the base images that deploy/docker/*.Dockerfile start FROM exist in the local Docker
# engine. With a registry they are simply pulled. Without one (the project's own machines: no
# image can be pulled there) they are created here:
#   debian:bookworm-slim      debootstrap (minbase) from the host's own Debian mirror, then
#                             `docker import`;
#   rust:<X.Y>-slim-bookworm  that Debian image plus the host's Rust toolchain (rustc, cargo,
#                             std), laid out as the official image lays it out
#                             (/usr/local/cargo/bin on PATH), plus gcc and libc6-dev.
# The Dockerfiles and docker-compose.yml are the same either way. Images that exist are left
# alone; run with --force to recreate the local ones. Needs root (debootstrap) when it has to
# build.
set -euo pipefail
cd "$(dirname "$0")/.."

FORCE=0
[ "${1:-}" = "--force" ] && FORCE=1

log() { printf '[docker-base] %s\n' "$*" >&2; }
die() { log "error: $*"; exit 1; }

command -v docker >/dev/null || die "docker is not installed"
docker info >/dev/null 2>&1 || die "the Docker engine does not answer (docker info)"

# The tags the Dockerfiles ask for: their ARG defaults, so this script and the Dockerfiles
# cannot disagree.
dockerfile=deploy/docker/sacmrl.Dockerfile
DEBIAN_IMAGE=$(sed -n 's/^ARG DEBIAN_IMAGE=//p' "$dockerfile" | head -1)
RUST_IMAGE=$(sed -n 's/^ARG RUST_IMAGE=//p' "$dockerfile" | head -1)
[ -n "$DEBIAN_IMAGE" ] && [ -n "$RUST_IMAGE" ] || die "no ARG DEBIAN_IMAGE/RUST_IMAGE in $dockerfile"
SUITE=${DEBIAN_IMAGE##*:}; SUITE=${SUITE%-slim}           # debian:bookworm-slim -> bookworm
RUST_WANT=${RUST_IMAGE#rust:}; RUST_WANT=${RUST_WANT%%-*} # rust:1.95-slim-bookworm -> 1.95

CACHE=.cache/docker
mkdir -p "$CACHE"
CLEANUP=()
trap 'rm -rf "${CLEANUP[@]}"' EXIT

have() { docker image inspect "$1" >/dev/null 2>&1; }
local_made() { [ "$(docker image inspect -f '{{index .Config.Labels "org.sacmrl.local-base"}}' "$1" 2>/dev/null)" = "true" ]; }
try_pull() { timeout 600 docker pull --quiet "$1" >/dev/null 2>&1; }

# The host's Debian mirror: the first deb URI of its apt sources (deb822 or one-line format).
host_mirror() {
  local uri=""
  if [ -f /etc/apt/sources.list.d/debian.sources ]; then
    uri=$(awk '/^URIs:/ {print $2; exit}' /etc/apt/sources.list.d/debian.sources)
  fi
  if [ -z "$uri" ] && [ -f /etc/apt/sources.list ]; then
    uri=$(awk '$1 == "deb" && $0 !~ /security/ {for (i = 2; i <= NF; i++) if ($i ~ /^[a-z]+:\/\//) {print $i; exit}}' /etc/apt/sources.list)
  fi
  printf '%s' "${DEBIAN_MIRROR:-$uri}"
}

make_debian() {
  command -v debootstrap >/dev/null || {
    [ "$(id -u)" -eq 0 ] || die "debootstrap is missing; install it (apt-get install debootstrap) or run as root"
    log "installing debootstrap"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends debootstrap >/dev/null
  }
  [ "$(id -u)" -eq 0 ] || die "creating $DEBIAN_IMAGE needs root (debootstrap)"
  local mirror rootfs tarball
  mirror=$(host_mirror)
  [ -n "$mirror" ] || die "no Debian mirror found in /etc/apt; set DEBIAN_MIRROR"
  tarball="$CACHE/$SUITE-slim-rootfs.tar"
  if [ ! -s "$tarball" ] || [ "$FORCE" = 1 ]; then
    rootfs=$(mktemp -d "${TMPDIR:-/tmp}/sacmrl-rootfs.XXXXXX")
    CLEANUP+=("$rootfs")
    log "debootstrap $SUITE (minbase) from the host's mirror into $rootfs"
    debootstrap --variant=minbase --include=ca-certificates "$SUITE" "$rootfs" "$mirror" \
      >"$CACHE/debootstrap.log" 2>&1 || { tail -20 "$CACHE/debootstrap.log" >&2; die "debootstrap failed"; }
    # Trust what the host trusts: a site CA (a TLS-inspecting proxy) must reach the image too,
    # or apt, pip and cargo inside the builds fail. A registry image has no such CA, nor needs it.
    if compgen -G "/usr/local/share/ca-certificates/*.crt" >/dev/null; then
      cp /usr/local/share/ca-certificates/*.crt "$rootfs/usr/local/share/ca-certificates/"
      chroot "$rootfs" update-ca-certificates >/dev/null 2>&1
    fi
    # Slim like the registry's -slim images: no docs, man pages or apt lists.
    cat >"$rootfs/etc/dpkg/dpkg.cfg.d/docker-slim" <<'CFG'
path-exclude /usr/share/doc/*
path-include /usr/share/doc/*/copyright
path-exclude /usr/share/man/*
path-exclude /usr/share/info/*
path-exclude /usr/share/locale/*
CFG
    printf 'APT::Install-Recommends "false";\nAPT::Install-Suggests "false";\n' >"$rootfs/etc/apt/apt.conf.d/docker-slim"
    find "$rootfs/usr/share/doc" -mindepth 1 -not -name copyright -not -type d -delete 2>/dev/null || true
    rm -rf "$rootfs"/usr/share/{man,info,locale}/* "$rootfs"/var/lib/apt/lists/* "$rootfs"/var/cache/apt/*.bin \
      "$rootfs"/var/log/*.log "$rootfs"/var/cache/debconf/*-old
    tar -C "$rootfs" --numeric-owner -cf "$tarball" .
  fi
  log "docker import $tarball as $DEBIAN_IMAGE"
  docker import \
    -c 'CMD ["bash"]' \
    -c 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    -c 'LABEL org.sacmrl.local-base=true' \
    "$tarball" "$DEBIAN_IMAGE" >/dev/null
}

make_rust() {
  command -v rustc >/dev/null || die "no Rust toolchain on this host to put into $RUST_IMAGE"
  local sysroot version ctx
  sysroot=$(rustc --print sysroot)
  version=$(rustc --version | awk '{print $2}')     # 1.95.0
  case "$version" in
    "$RUST_WANT"|"$RUST_WANT".*) ;;
    *) die "$RUST_IMAGE wants Rust $RUST_WANT but this host has $version";;
  esac
  ctx=$(mktemp -d "${TMPDIR:-/tmp}/sacmrl-rustctx.XXXXXX")
  CLEANUP+=("$ctx")
  log "copying the host's Rust $version toolchain ($sysroot) into a build context"
  mkdir -p "$ctx/toolchain"
  cp -a "$sysroot/bin" "$ctx/toolchain/"
  # lib/ holds librustc_driver and rustlib/<host>/{lib,bin}; share/ is only docs.
  cp -a "$sysroot/lib" "$ctx/toolchain/"
  rm -rf "$ctx/toolchain/lib/rustlib/src" "$ctx/toolchain/lib/rustlib/"*/analysis
  cp deploy/docker/base/rust-local.Dockerfile "$ctx/Dockerfile"
  log "building $RUST_IMAGE from $DEBIAN_IMAGE"
  docker build -q --build-arg DEBIAN_IMAGE="$DEBIAN_IMAGE" --build-arg RUST_VERSION="$version" \
    -t "$RUST_IMAGE" "$ctx" >/dev/null
}

ensure() { # image maker
  local image=$1 maker=$2
  if have "$image" && ! { [ "$FORCE" = 1 ] && local_made "$image"; }; then
    log "$image: present"
    return
  fi
  if [ "$FORCE" = 0 ] && try_pull "$image"; then
    log "$image: pulled"
    return
  fi
  log "$image: not in the engine and not pullable; creating it locally"
  "$maker"
  log "$image: created ($(docker image inspect -f '{{.Size}}' "$image" | awk '{printf "%.0f MB", $1/1e6}'))"
}

ensure "$DEBIAN_IMAGE" make_debian
ensure "$RUST_IMAGE" make_rust
