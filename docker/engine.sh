#!/bin/sh
# Docker for `make test-compose` on a Debian machine: what is missing is installed from Debian
# packages (root with apt), dockerd is started if none runs (and only that one is stopped again),
# the compose v2 plugin comes from Debian trixie's docker-compose package (bookworm's is compose v1,
# which rejects the top-level `name`), and a base image is built from Debian packages when the
# registry's cannot be pulled.
#
#   docker/engine.sh ensure     # installs/starts what is missing; prints why and exits 3 if it can't
#   docker/engine.sh base       # prints the base image to build from (building it if need be)
#   docker/engine.sh index      # prints the host pip's index URL (empty: pip's default)
#   docker/engine.sh stop       # stops the dockerd that `ensure` started, if any
set -eu

STATE=${RIGIDSWARM_DOCKER_STATE:-/tmp/rigidswarm-docker}
LOCAL_BASE=rigidswarm-base:bookworm
REGISTRY_BASE=python:3.11-slim
WAIT_S=60
mkdir -p "$STATE"

say() { echo "docker/engine.sh: $*" >&2; }
can_apt() { [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; }
engine_up() { docker info >/dev/null 2>&1; }
compose_v2() { docker compose version --short 2>/dev/null | grep -q '^v\{0,1\}2'; }

# The host's own Debian mirror (first deb.* URI in its apt sources), so no host is named here.
mirror() {
  grep -rhoE '^(URIs:|deb) +[a-z]+://[^ ]+/debian/?( |$)' /etc/apt/sources.list \
      /etc/apt/sources.list.d 2>/dev/null | awk '{print $2}' | grep -v security | head -n1
}

apt_install() {
  can_apt || return 1
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null
}

install_compose_v2() {
  # trixie's docker-compose .deb, fetched with a throw-away apt configuration: the machine's
  # sources and package state are not touched; only the plugin binary is kept.
  m=$(mirror); [ -n "$m" ] || { say "no Debian mirror in the apt sources"; return 1; }
  d=$(mktemp -d); chmod 755 "$d"  # apt downloads as user _apt
  mkdir -p "$d/lists/partial" "$d/cache/archives/partial"
  echo "deb [signed-by=/usr/share/keyrings/debian-archive-keyring.gpg] $m trixie main" \
      > "$d/trixie.list"
  set -- -o Dir::Etc::SourceList="$d/trixie.list" -o Dir::Etc::SourceParts=/dev/null \
         -o Dir::State::Lists="$d/lists" -o Dir::Cache="$d/cache" -o APT::Get::List-Cleanup=0
  apt-get "$@" update -qq
  (cd "$d" && apt-get "$@" download docker-compose >/dev/null)
  dpkg-deb -x "$d"/docker-compose_*.deb "$d/x"
  mkdir -p /usr/local/lib/docker/cli-plugins
  install -m 0755 "$d/x/usr/libexec/docker/cli-plugins/docker-compose" \
      /usr/local/lib/docker/cli-plugins/docker-compose
  rm -rf "$d"
}

start_dockerd() {
  command -v dockerd >/dev/null 2>&1 || return 1
  [ "$(id -u)" = 0 ] || return 1
  setsid dockerd >"$STATE/dockerd.log" 2>&1 < /dev/null &
  echo $! > "$STATE/dockerd.pid"
  i=0
  while ! engine_up; do
    i=$((i + 1)); [ $i -le $WAIT_S ] || { say "dockerd did not start in ${WAIT_S}s (see $STATE/dockerd.log)"; return 1; }
    sleep 1
  done
  say "started dockerd (pid $(cat "$STATE/dockerd.pid"))"
}

ensure() {
  if ! command -v docker >/dev/null 2>&1 || ! command -v dockerd >/dev/null 2>&1; then
    if ! engine_up; then
      apt_install docker.io || { echo "no Docker engine and no root with apt to install one"; exit 3; }
    fi
  fi
  engine_up || start_dockerd || { echo "no Docker engine runs and none can be started here"; exit 3; }
  if ! compose_v2; then
    can_apt || { echo "docker compose v2 is missing and cannot be installed without root and apt"; exit 3; }
    install_compose_v2 || { echo "docker compose v2 could not be installed from Debian trixie"; exit 3; }
  fi
}

# A minimal Debian with python3 and venv, trusting what this host trusts (its local CAs), so
# pip inside a build reaches the same package index as pip on the host.
build_local_base() {
  command -v debootstrap >/dev/null 2>&1 || apt_install debootstrap
  suite=$(. /etc/os-release && echo "$VERSION_CODENAME")
  root=$(mktemp -d)
  say "debootstrap $suite into $root (a few minutes)"
  debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates \
      "$suite" "$root" "$(mirror)" >"$STATE/debootstrap.log" 2>&1
  if ls /usr/local/share/ca-certificates/*.crt >/dev/null 2>&1; then
    cp /usr/local/share/ca-certificates/*.crt "$root/usr/local/share/ca-certificates/"
    chroot "$root" update-ca-certificates >/dev/null
  fi
  chroot "$root" apt-get clean
  rm -rf "$root/var/lib/apt/lists/"* "$root/usr/share/doc/"* "$root/usr/share/man/"* \
         "$root/usr/share/locale/"* "$root/var/cache/"* "$root/var/log/"*
  tar -C "$root" -c . | docker import - "$LOCAL_BASE" >/dev/null
  rm -rf "$root"
}

base() {
  if docker image inspect "$LOCAL_BASE" >/dev/null 2>&1; then echo "$LOCAL_BASE"; return; fi
  if [ -z "${RIGIDSWARM_LOCAL_BASE:-}" ] && timeout 60 docker pull -q "$REGISTRY_BASE" >/dev/null 2>&1; then
    echo "$REGISTRY_BASE"; return
  fi
  build_local_base
  echo "$LOCAL_BASE"
}

stop() {
  [ -f "$STATE/dockerd.pid" ] || return 0
  pid=$(cat "$STATE/dockerd.pid"); rm -f "$STATE/dockerd.pid"
  kill "$pid" 2>/dev/null || return 0
  i=0
  while kill -0 "$pid" 2>/dev/null && [ $i -lt 30 ]; do i=$((i + 1)); sleep 1; done
  say "stopped dockerd (pid $pid)"
}

# The package index pip uses on this host (its config or environment), passed to the image build.
index() {
  if [ -n "${PIP_INDEX_URL:-}" ]; then echo "$PIP_INDEX_URL"; return; fi
  "${PYTHON:-python3}" -m pip config get global.index-url 2>/dev/null || true
}

case "${1:-}" in
  ensure) ensure ;;
  index) index ;;
  base) base ;;
  stop) stop ;;
  *) echo "usage: $0 ensure|base|index|stop" >&2; exit 2 ;;
esac
