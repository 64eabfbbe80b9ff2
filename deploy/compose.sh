#!/usr/bin/env bash
# `docker compose -f deploy/compose.yaml "$@"`, or Compose v1's
# `docker-compose` where the v2 plugin is not installed.
#   deploy/compose.sh ps | logs -f learner | up -d --no-build actor-3 actor-4 | down
set -euo pipefail
file="$(cd "$(dirname "$0")" && pwd)/compose.yaml"
if docker compose version >/dev/null 2>&1; then
  exec docker compose -f "$file" "$@"
elif command -v docker-compose >/dev/null 2>&1; then
  exec docker-compose -f "$file" "$@"
fi
echo "deploy/compose.sh: neither 'docker compose' nor 'docker-compose' is installed" >&2
exit 1
