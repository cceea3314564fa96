#!/bin/sh
# Stand-ins for the two public images the compose team uses, for a Docker engine that can reach
# no image registry (an air-gapped lab, a build machine behind a package mirror only):
#   python:3.11-slim    Debian bookworm's Python 3.11 made with debootstrap, pip usable as root,
#                       trusting this host's certificate authorities (so pip reaches its index);
#   eclipse/zenoh:1.10.2  bite's own Python router (`bite router`) behind an entrypoint that takes
#                       zenohd's flags (-l/--listen, -c/--config, --no-multicast-scouting).
# A team run through them is a test of bite's images and compose file, not of the official zenohd.
# Needs root, debootstrap and a Debian mirror.  Usage (from the repository root):
#   sh deployments/offline-images.sh [MIRROR]
set -eu
mirror=${1:-http://deb.debian.org/debian}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

if ! docker image inspect localbase:bookworm >/dev/null 2>&1; then
  debootstrap --variant=minbase --include=python3,python3-venv,python3-pip,ca-certificates \
    bookworm "$work/rootfs" "$mirror"
  tar -C "$work/rootfs" -c . | docker import - localbase:bookworm
  rm -rf "$work/rootfs"
fi

mkdir -p "$work/python" "$work/python/ca"
cp /usr/local/share/ca-certificates/*.crt "$work/python/ca/" 2>/dev/null || true
cat >"$work/python/Dockerfile" <<'DOCKERFILE'
FROM localbase:bookworm
COPY ca/ /usr/local/share/ca-certificates/
RUN update-ca-certificates \
 && ln -sf /usr/bin/python3 /usr/local/bin/python && ln -sf /usr/bin/pip3 /usr/local/bin/pip \
 && rm -f /usr/lib/python3.11/EXTERNALLY-MANAGED
ENV LANG=C.UTF-8
DOCKERFILE
docker build -q -t python:3.11-slim "$work/python"

docker build -q -f deployments/Dockerfile -t bite:latest .
mkdir -p "$work/zenoh"
cat >"$work/zenoh/zenohd" <<'ENTRY'
#!/bin/sh
# zenohd's flags, mapped onto `bite router` (multicast scouting is always off there)
set -eu
n=$#
while [ "$n" -gt 0 ]; do
  case "$1" in
    -l|--listen) set -- "$@" --listen "$2"; shift 2; n=$((n - 2)) ;;
    -c|--config) set -- "$@" --config "$2"; shift 2; n=$((n - 2)) ;;
    --no-multicast-scouting) shift; n=$((n - 1)) ;;
    *) echo "zenohd stand-in: unsupported flag $1" >&2; exit 2 ;;
  esac
done
exec bite router "$@"
ENTRY
chmod 0755 "$work/zenoh/zenohd"
cat >"$work/zenoh/Dockerfile" <<'DOCKERFILE'
FROM bite:latest
COPY zenohd /usr/local/bin/zenohd
HEALTHCHECK NONE
ENTRYPOINT ["zenohd"]
DOCKERFILE
docker build -q -t eclipse/zenoh:1.10.2 "$work/zenoh"
docker image ls --format '{{.Repository}}:{{.Tag}} {{.Size}}' | grep -E '^(localbase|python|eclipse/zenoh|bite):'
