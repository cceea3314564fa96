#!/bin/sh
# Run the compose team on a real Docker engine to the end of its mission, then tear it down.
#
# Builds the image once, starts the router, the simulated AIBO world and one agent per robot, waits
# (bounded) for every agent container to exit, prints each agent's exit code and last log line, and
# removes the containers and the network whatever happened. Exit 0 only when every agent exited 0.
# Not part of CI: it needs a Docker engine (with no image registry, see deployments/offline-images.sh).
#
# Usage, from the repository root:  sh deployments/test-compose.sh [COMPOSE_FILE]
# Environment: COMPOSE ("docker compose" or "docker-compose"; default: v2 if present, else v1),
#              PROJECT (default bite-test), TIMEOUT (seconds for the mission, default 300).
set -eu
file=${1:-deployments/compose/docker-compose.yml}
project=${PROJECT:-bite-test}
timeout_s=${TIMEOUT:-300}
if [ -z "${COMPOSE:-}" ]; then
  if docker compose version >/dev/null 2>&1; then COMPOSE="docker compose"
  elif command -v docker-compose >/dev/null 2>&1; then COMPOSE=docker-compose
  else echo "test-compose: neither 'docker compose' (v2) nor 'docker-compose' (v1) is installed" >&2; exit 2
  fi
fi
dc() { $COMPOSE -p "$project" -f "$file" "$@"; }
cleanup() { dc down --remove-orphans --timeout 5 >/dev/null 2>&1 || true; }
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

echo "== $($COMPOSE version | head -n 1); $(docker version --format 'engine {{.Server.Version}}')"
agents=$(dc config --services | grep '^agent-' | sort | tr '\n' ' ')
echo "== agents: $agents"
builders=$(dc config | awk '/^services:/ {s = 1; next} s && /^[^ ]/ {s = 0}
  s && /^  [^ ]/ {svc = $1} s && /^    build:/ {sub(":", "", svc); print svc}' | tr '\n' ' ')
before=$(docker image inspect -f '{{.Id}}' bite:latest 2>/dev/null || echo none)
start=$(date +%s)
dc build --quiet
after=$(docker image inspect -f '{{.Id}}' bite:latest)
[ "$before" = "$after" ] && what="unchanged" || what="rebuilt"
echo "== built in $(( $(date +%s) - start )) s by: $builders(bite:latest $(echo "${after#sha256:}" | cut -c1-12), $what)"
dc up -d
ids=""
for a in $agents; do ids="$ids $(dc ps -q "$a")"; done
echo "== started; waiting (at most ${timeout_s} s) for the mission"
sim=$(dc ps -q aibo-sim)
health=$(mktemp)
# the simulator's health, sampled every 2 s while the agents run (bounded by the timeout)
( n=0; while [ "$n" -lt "$timeout_s" ]; do
    docker inspect -f '{{.State.Health.Status}}' "$sim" >>"$health" 2>/dev/null || true
    sleep 2; n=$((n + 2))
  done ) &
sampler=$!
# shellcheck disable=SC2086  # ids is a list of container ids
if ! codes=$(timeout "$timeout_s" docker wait $ids); then
  kill "$sampler" 2>/dev/null || true
  echo "test-compose: the agents did not all exit within ${timeout_s} s" >&2
  dc ps >&2
  exit 1
fi
kill "$sampler" 2>/dev/null || true
echo "== mission over after $(( $(date +%s) - start )) s (build included)"
echo "== aibo-sim health while the agents ran: $(sort "$health" | uniq -c | awk '{printf "%s %s; ", $2, $1}')samples every 2 s"
rm -f "$health"
failed=0
i=0
for a in $agents; do  # docker wait printed the codes in the order of $ids, which follows $agents
  i=$((i + 1))
  code=$(echo "$codes" | sed -n "${i}p")
  id=$(echo "$ids" | tr ' ' '\n' | grep . | sed -n "${i}p")
  echo "$a: exit $code; last log line: $(docker logs --tail 1 "$id" 2>&1)"
  [ "$code" = 0 ] || failed=1
done
dc down --remove-orphans --timeout 5
trap - EXIT
if [ "$failed" = 0 ]; then echo "== every agent exited 0"; else echo "== some agent failed" >&2; fi
exit "$failed"
