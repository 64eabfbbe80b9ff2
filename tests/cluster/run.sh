#!/usr/bin/env bash
# shellcheck disable=SC2317 # the wait conditions are called through wait_for
# The cluster test (issue 5): the compose cluster of deploy/ under faults.
#
#   tests/cluster/run.sh              # build (scripts/cluster.sh --build-only), then test
#   tests/cluster/run.sh --no-build   # use the images already built
#
# Steps, each with its own deadline, each outcome printed (PASS/FAIL):
#   build; up with 2 actors (mutual TLS + access control, credentials made
#   by the one-shot certs service) and wait for training progress (learner
#   updates > 0) and both actors on policy version >= 1; intruders on the
#   compose network without valid credentials get nothing through; each
#   actor container holds only its own certificate; 2 more actors (actor-3, actor-4),
#   the learner sees 4; docker kill one actor, training continues; one
#   actor off the compose network for 30 s, it recovers by itself (learner
#   alive again, batches sent again); restart the learner container, it
#   resumes from its checkpoint and the actors reconnect; down -v.
# Runs as compose project maxent-ctest with tests/cluster/cluster.env
# (InvertedPendulum-v5, --start-steps 1000, --checkpoint-every 200), so it
# does not touch a cluster started by scripts/cluster.sh. Exit status 0
# when every step passed. Needs docker with compose (v2 plugin or v1) and
# python3 (to read the JSON status files).
set -uo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
cd "$root" || exit 1
project=maxent-ctest
envfile="$root/tests/cluster/cluster.env"
build=1
[ "${1:-}" = --no-build ] && build=0
compose() { deploy/compose.sh --env-file "$envfile" -p "$project" "$@"; }

start=$(date +%s)
results=()
failed=0
now() { date +%s; }
say() { echo "[cluster-test +$(( $(now) - start ))s] $*"; }
outcome() { # name PASS|FAIL detail
  results+=("$(printf '%-4s %-22s %s' "$2" "$1" "$3")")
  say "$2 $1: $3"
  [ "$2" = PASS ] || failed=1
}

# --- reading state ---------------------------------------------------------
learner_id() { compose ps -q learner 2>/dev/null | head -1; }
actor_ids() { # running actor containers (services actor-1 .. actor-8, and the shared-certificate actor)
  local id
  for id in $(compose ps -q 2>/dev/null); do
    case "$(docker inspect -f '{{index .Config.Labels "com.docker.compose.service"}}' "$id" 2>/dev/null)" in actor|actor-*) ;; *) continue ;; esac
    [ "$(docker inspect -f '{{.State.Running}}' "$id" 2>/dev/null)" = true ] && echo "$id"
  done
}
# json CONTAINER FILE EXPR: EXPR (python, over the JSON object's fields) of a status file.
json() {
  docker exec "$1" cat "$2" 2>/dev/null | python3 -c '
import json, sys
try:
    d = json.load(sys.stdin)
    print(eval(sys.argv[1], {"len": len, "min": min, "max": max}, d))
except Exception:
    pass' "$3"
}
L() { json "$(learner_id)" /data/status.json "$1"; }
A() { json "$1" /tmp/actor-status.json "$2"; }
# wait_for SECONDS FUNCTION: polls FUNCTION every 2 s until it succeeds; 1 on timeout.
wait_for() {
  local until=$(( $(now) + $1 ))
  while [ "$(now)" -lt "$until" ]; do
    "$2" && return 0
    sleep 2
  done
  "$2"
}
ge() { [ -n "$1" ] && [ "$1" -ge "$2" ] 2>/dev/null; }
gt() { [ -n "$1" ] && [ "$1" -gt "$2" ] 2>/dev/null; }

cleanup() {
  docker rm -f "$project-intruder-plain" "$project-intruder-nocert" "$project-intruder-fakeca" >/dev/null 2>&1 || true
  compose down -v --remove-orphans -t 20 >/dev/null 2>&1 || true
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# --- 0. build --------------------------------------------------------------
compose down -v --remove-orphans -t 5 >/dev/null 2>&1 || true   # leftovers of an earlier run
if [ "$build" = 1 ]; then
  t=$(now)
  if scripts/cluster.sh --build-only; then
    outcome build PASS "images built in $(( $(now) - t )) s: $(docker image ls --format '{{.Repository}}:{{.Tag}}={{.Size}}' | grep -E '^maxent-(base|learner|actor):local=' | tr '\n' ' ')"
  else
    outcome build FAIL "scripts/cluster.sh --build-only failed"; exit 1
  fi
fi

# --- 1. up with 2 actors ---------------------------------------------------
t_up=$(now)
if ! compose up -d --no-build; then
  outcome up FAIL "compose up failed"; exit 1
fi
min_actor_version() { # the smallest policy_version over the running actors
  local id v m=""
  for id in $(actor_ids); do
    v=$(A "$id" policy_version); [ -n "$v" ] || { echo -1; return; }
    if [ -z "$m" ] || [ "$v" -lt "$m" ]; then m=$v; fi
  done
  echo "${m:--1}"
}
first_v2=""
progress() {
  local u v
  u=$(L updates); v=$(min_actor_version)
  if [ -z "$first_v2" ] && ge "$v" 2; then first_v2=$(( $(now) - t_up )); fi
  gt "$u" 0 && ge "$v" 1 && [ "$(actor_ids | wc -l)" -eq 2 ]
}
if wait_for 240 progress; then
  t_progress=$(( $(now) - t_up ))
  both_v2() { ge "$(min_actor_version)" 2; }
  wait_for 120 both_v2 && [ -z "$first_v2" ] && first_v2=$(( $(now) - t_up ))
  outcome up-2-actors PASS "updates>0 and both actors on policy >=1 after ${t_progress} s; both on policy >=2 ${first_v2:-never} s after up (learner updates $(L updates), policy $(L policy_version), actors_alive $(L 'len(actors_alive)'))"
else
  outcome up-2-actors FAIL "after 240 s: learner updates '$(L updates)', min actor policy '$(min_actor_version)', actors running $(actor_ids | wc -l)"
fi

# --- 1a. one identity per actor container -----------------------------------
# Each actor service holds its own certificate and key only (actor-aN),
# and runs as that id; no shared actor certificate exists by default.
own_keys=0
for id in $(actor_ids); do
  aid=$(A "$id" actor_id)
  keys=$(docker exec "$id" sh -c 'ls /pki/*.key' 2>/dev/null | tr '\n' ' ')
  say "actor $aid holds: $keys"
  [ "$keys" = "/pki/actor-$aid.key " ] && own_keys=$((own_keys + 1))
done
shared_cert=$(docker exec "$(actor_ids | head -1)" sh -c 'ls /pki/actor.key 2>/dev/null' | wc -l)
if [ "$own_keys" = 2 ] && [ "$shared_cert" = 0 ]; then
  outcome own-identities PASS "each of the 2 actor containers holds only its own key (actor-<id>.key) and runs as that id; no shared actor certificate"
else
  outcome own-identities FAIL "$own_keys/2 actor containers hold only their own key; shared certificate present: $shared_cert"
fi

# --- 1b. intruders on the compose network -----------------------------------
# The cluster runs mutual TLS + access control: a container on its network
# without the run's credentials gets nothing through. Three tries, 20 s each:
# plain zenoh to the TLS port, TLS without a client certificate, and an
# actor certificate of a CA the learner does not trust (made here).
net=$(docker inspect -f '{{range $k, $v := .NetworkSettings.Networks}}{{$k}} {{end}}' "$(learner_id)" | awk '{print $1}')
fake=$(mktemp -d)
# A CA the learner does not trust; its actor certificate presented with the
# real CA as the trust root (so the learner's client-certificate check is
# what refuses it). And a zenoh config that trusts the real CA but has no
# client certificate.
docker cp "$(learner_id):/pki/ca.pem" "$fake/real-ca.pem"
"${MAXENT_BIN_DIR:-target/release}/learner" certs --out "$fake/pki" --shared-actor-cert >/dev/null
cp "$fake/real-ca.pem" "$fake/pki/ca.pem"
printf '{ transport: { link: { tls: { root_ca_certificate: "/fake/real-ca.pem" } } } }\n' > "$fake/nocert.json5"
chmod -R a+rX "$fake"; chmod a+r "$fake"/pki/*.key
intruders_started=0
intruder() { # NAME ARGS...: an actor container on the network for 20 s, without the image's MAXENT_TLS
  local name=$1; shift
  docker rm -f "$project-$name" >/dev/null 2>&1 || true
  docker run -d --name "$project-$name" --network "$net" --entrypoint env -v "$fake:/fake:ro" \
    "maxent-actor:${MAXENT_TAG:-local}" -u MAXENT_TLS timeout 20 actor --run cluster-test --id "$name" "$@" >/dev/null \
    && intruders_started=$((intruders_started + 1))
}
intruder intruder-plain --connect tcp/learner:7447
intruder intruder-nocert --connect tls/learner:7447 --mode client --config /fake/nocert.json5
intruder intruder-fakeca --connect tls/learner:7447 --tls /fake/pki
epoch0=$(L epoch)
seen_intruder=0
still_trying=0
for i in $(seq 1 10); do
  case "$(L 'actors_alive')" in *intruder*) seen_intruder=1 ;; esac
  if [ "$i" = 5 ]; then # 10 s in: each intruder is still trying (not stopped by a bad flag)
    for n in intruder-plain intruder-nocert intruder-fakeca; do
      [ "$(docker inspect -f '{{.State.Running}}' "$project-$n" 2>/dev/null)" = true ] && still_trying=$((still_trying + 1))
    done
  fi
  sleep 2
done
intruder_log=0
for n in intruder-plain intruder-nocert intruder-fakeca; do
  logs=$(docker logs "$project-$n" 2>&1 | sed 's/\x1b\[[0-9;]*m//g')
  if echo "$logs" | grep -q "joined run"; then intruder_log=$((intruder_log + 1)); fi
  say "$n (20 s): $(echo "$logs" | grep -v '^ *$' | tail -1 | cut -c1-220)"
done
tls_on=$(compose logs --no-color learner 2>/dev/null | grep -c "mutual TLS with access control" || true)
docker rm -f "$project-intruder-plain" "$project-intruder-nocert" "$project-intruder-fakeca" >/dev/null 2>&1 || true
rm -rf "$fake"
if [ "$intruders_started" = 3 ] && [ "$still_trying" = 3 ] && [ "$seen_intruder" = 0 ] && [ "${intruder_log:-0}" = 0 ] && ge "${tls_on:-0}" 1 \
  && [ -n "$epoch0" ] && [ "$(L epoch)" = "$epoch0" ] && ge "$(min_actor_version)" 1; then
  outcome intruders PASS "the learner runs mutual TLS + access control; no credentials, no certificate, another CA's certificate: none reached the learner in 20 s (actors_alive $(L 'actors_alive'))"
else
  outcome intruders FAIL "started $intruders_started/3, still trying after 10 s $still_trying/3, seen in actors_alive: $seen_intruder, joined: ${intruder_log:-?}, TLS log lines: ${tls_on:-0}, epoch '$epoch0' -> '$(L epoch)', actors_alive $(L 'actors_alive')"
fi

# --- 2. scale to 4 ---------------------------------------------------------
t=$(now)
compose up -d --no-build actor-3 actor-4 >/dev/null 2>&1
sees4() { [ "$(L 'len(actors_alive)')" = 4 ]; }
if wait_for 120 sees4; then
  outcome scale-to-4 PASS "learner sees 4 actors after $(( $(now) - t )) s: $(L 'actors_alive')"
else
  outcome scale-to-4 FAIL "after 120 s actors_alive '$(L 'actors_alive')', running $(actor_ids | wc -l)"
fi

# shellcheck disable=SC2046 # one argument per container
stats() { docker stats --no-stream --format '{{.Name}} cpu={{.CPUPerc}} mem={{.MemUsage}}' $(learner_id) $(actor_ids) 2>/dev/null | sed 's/ \/ [^ ]*$//' | tr '\n' ';'; }
say "docker stats: $(stats)"
say "learner: $(L '"updates/s %.0f, inserts/s %.0f, paused %s, policy lag %.1f" % (updates_per_s, inserts_per_s, paused, mean_policy_lag)')"

# --- 3. kill one actor -----------------------------------------------------
victim=$(actor_ids | head -1)
vid=$(A "$victim" actor_id)
u0=$(L updates)
t=$(now)
docker kill "$victim" >/dev/null
sleep 1
expect=$(actor_ids | wc -l)   # 3: a killed container stays down (docker kill counts as a manual stop)
after_kill() {
  local n u
  n=$(L 'len(actors_alive)'); u=$(L updates)
  [ "$n" = "$expect" ] && gt "$u" $(( ${u0:-0} + 200 ))
}
if wait_for 120 after_kill; then
  outcome kill-actor PASS "killed $vid; after $(( $(now) - t )) s the learner sees $expect actors and updates went $u0 -> $(L updates)"
else
  outcome kill-actor FAIL "killed $vid; after 120 s actors_alive '$(L 'len(actors_alive)')', updates $u0 -> '$(L updates)'"
fi

# --- 4. network partition of one actor for 30 s ----------------------------
part=$(actor_ids | head -1)
pid=$(A "$part" actor_id)
net=$(docker inspect -f '{{range $k, $v := .NetworkSettings.Networks}}{{$k}} {{end}}' "$part" | awk '{print $1}')
docker network disconnect "$net" "$part"
t=$(now)
lost=never
while [ $(( $(now) - t )) -lt 30 ]; do
  if [ "$lost" = never ] && [ "$(A "$part" learner_alive)" = False ]; then lost="$(( $(now) - t )) s"; fi
  sleep 2
done
seen_during=$(L 'len(actors_alive)')
b0=$(A "$part" batches_sent)
docker network connect "$net" "$part"
t=$(now)
recovered() { [ "$(A "$part" learner_alive)" = True ] && gt "$(A "$part" batches_sent)" "${b0:-0}" && [ "$(L 'len(actors_alive)')" = "$expect" ]; }
if wait_for 120 recovered; then
  outcome partition-30s PASS "$pid off $net for 30 s: learner_alive false after $lost, learner saw $seen_during actors; reconnected $(( $(now) - t )) s after connect: learner_alive true, batches_sent $b0 -> $(A "$part" batches_sent), dropped $(A "$part" batches_dropped), learner sees $(L 'len(actors_alive)')"
else
  outcome partition-30s FAIL "$pid: 120 s after connect learner_alive '$(A "$part" learner_alive)', batches_sent $b0 -> '$(A "$part" batches_sent)', learner sees '$(L 'len(actors_alive)')'"
fi

# --- 5. restart the learner ------------------------------------------------
lid=$(learner_id)
u1=$(L updates)
v1=$(min_actor_version)
t=$(now)
docker restart -t 60 "$lid" >/dev/null
resumed() {
  local r n u
  r=$(L resumed_from_updates); n=$(L 'len(actors_alive)'); u=$(L updates)
  gt "$r" 0 && gt "$u" "$r" && [ "$n" = "$expect" ] && gt "$(min_actor_version)" "${v1:-0}"
}
if wait_for 180 resumed; then
  outcome restart-learner PASS "restarted at updates $u1; resumed_from_updates $(L resumed_from_updates), $(( $(now) - t )) s later updates $(L updates), actors_alive $(L 'len(actors_alive)'), actors' policy $v1 -> >=$(min_actor_version)"
else
  outcome restart-learner FAIL "restarted at updates $u1; after 180 s resumed_from_updates '$(L resumed_from_updates)', updates '$(L updates)', actors_alive '$(L 'len(actors_alive)')', min actor policy $v1 -> '$(min_actor_version)'"
fi
say "health: $(for id in $(learner_id) $(actor_ids); do docker inspect -f '{{.Name}}={{.State.Health.Status}}' "$id"; done | tr '\n' ' ')"

if [ "$failed" != 0 ]; then
  say "learner log (last 40 lines):"
  compose logs --no-color --tail 40 learner 2>/dev/null || true
fi

# --- 6. down ---------------------------------------------------------------
compose down -v --remove-orphans -t 30 >/dev/null 2>&1
left=$(docker ps -aq --filter "label=com.docker.compose.project=$project" | wc -l)
vols=$(docker volume ls -q --filter "label=com.docker.compose.project=$project" | wc -l)
if [ "$left" = 0 ] && [ "$vols" = 0 ]; then
  outcome down PASS "no container or volume of $project left"
else
  outcome down FAIL "$left containers and $vols volumes of $project left"
fi

echo
echo "cluster test: $(( $(now) - start )) s"
printf '%s\n' "${results[@]}"
exit "$failed"
