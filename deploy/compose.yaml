# maxent as a local cluster: one learner and N actors on one machine.
#
#   scripts/cluster.sh [--actors N]                      # build the images, then up
#   docker compose -f deploy/compose.yaml up -d                       # learner, actor-1, actor-2
#   docker compose -f deploy/compose.yaml up -d actor-3 actor-4       # two more, each its own identity
#   docker-compose -f deploy/compose.yaml ...                         (Compose v1)
#
# Settings come from the environment or deploy/.env (an example with the
# defaults is committed). The images are made by deploy/build.sh, which
# pulls nothing; `up` only uses them (scripts/cluster.sh passes --no-build).
# The README's "Local cluster" section explains the CPU limits, and its
# "Security" section the credentials: the one-shot `certs` service makes
# them on the first `up` (learner certs), each service mounts only its own
# (one certificate per actor service, a1 .. a8), and the learner and
# actors speak mutual TLS with access control.
# What every actor service is (see actor-1 below).
x-actor: &actor
  image: maxent-actor:${MAXENT_TAG:-local}
  build:
    context: .
    dockerfile: Dockerfile.actor
    args:
      BASE_IMAGE: ${BASE_IMAGE:-maxent-base:local}
  environment: &actor-env
    MAXENT_RUN: ${MAXENT_RUN:-cluster}
    MAXENT_ACTOR_ENVS: ${MAXENT_ACTOR_ENVS:-1}
    MAXENT_CONNECT: tls/learner:7447
    MAXENT_TLS: /pki
    MAXENT_ACTOR_ARGS: ${MAXENT_ACTOR_ARGS:-}
  depends_on:
    certs:
      condition: service_completed_successfully
    learner:
      condition: service_started
  # A ceiling per actor, not a reservation: the learner's rate limiter
  # (one update per inserted transition) pauses actors that run ahead,
  # so together they use a fraction of the second core.
  cpus: ${MAXENT_ACTOR_CPUS:-0.25}
  cpu_shares: 512
  healthcheck:
    test: ["CMD", "maxent-healthcheck", "/tmp/actor-status.json", "10"]
    interval: 10s
    timeout: 5s
    retries: 3
    start_period: 30s
  stop_grace_period: 10s
  restart: unless-stopped

services:
  certs:
    image: maxent-learner:${MAXENT_TAG:-local}
    entrypoint: ["maxent-certs-entrypoint"]
    # Root, to hand the keys to the services' user (10001) on their volumes.
    user: "0:0"
    environment:
      MAXENT_CERTS_ARGS: ${MAXENT_CERTS_ARGS:-}
      MAXENT_CERTS_ROTATE: ${MAXENT_CERTS_ROTATE:-0}
      MAXENT_SHARED_ACTOR_CERT: ${MAXENT_SHARED_ACTOR_CERT:-0}
    volumes:
      - pki-ca:/pki-ca
      - pki-learner:/pki-learner
      - pki-actor:/pki-actor
      - pki-actor-1:/pki-actor-1
      - pki-actor-2:/pki-actor-2
      - pki-actor-3:/pki-actor-3
      - pki-actor-4:/pki-actor-4
      - pki-actor-5:/pki-actor-5
      - pki-actor-6:/pki-actor-6
      - pki-actor-7:/pki-actor-7
      - pki-actor-8:/pki-actor-8
    restart: "no"

  learner:
    image: maxent-learner:${MAXENT_TAG:-local}
    build:
      context: .
      dockerfile: Dockerfile.learner
      args:
        BASE_IMAGE: ${BASE_IMAGE:-maxent-base:local}
    environment:
      MAXENT_RUN: ${MAXENT_RUN:-cluster}
      MAXENT_ENV: ${MAXENT_ENV:-Hopper-v5}
      MAXENT_ALGO: ${MAXENT_ALGO:-sac}
      MAXENT_SEED: ${MAXENT_SEED:-1}
      MAXENT_LEARNER_ARGS: ${MAXENT_LEARNER_ARGS:-}
      MAXENT_RESUME: ${MAXENT_RESUME:-auto}
      MAXENT_CHECKPOINT_BUFFER: ${MAXENT_CHECKPOINT_BUFFER:-1}
      MAXENT_LISTEN: tls/0.0.0.0:7447
      MAXENT_TLS: /pki
    # Checkpoint (learner.safetensors, meta.json, policy.safetensors),
    # metrics.csv and status.json; the learner's credentials.
    volumes:
      - learner-data:/data
      - pki-learner:/pki:ro
    depends_on:
      certs:
        condition: service_completed_successfully
    # The update is one thread (--threads 1); a whole core, and twice an
    # actor's weight when the cores are contended.
    cpus: ${MAXENT_LEARNER_CPUS:-1.0}
    cpu_shares: 2048
    healthcheck:
      test: ["CMD", "maxent-healthcheck", "/data/status.json", "30"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 60s
    # SIGTERM makes the learner checkpoint; give it time to write.
    stop_grace_period: 60s
    restart: unless-stopped

  # One service per actor identity: actor-N runs as actor id aN with only
  # its own certificate (actor-aN.pem/.key) on its own volume, so a
  # compromised container can speak for no other actor. actor-1 and actor-2
  # start with `up`; actor-3 .. actor-8 when named (`up -d actor-3`, or
  # scripts/cluster.sh --actors N). Beyond 8, or to `--scale`: the `actor`
  # service below, on one shared certificate (an explicit opt-in).
  actor-1:
    <<: *actor
    environment:
      <<: *actor-env
      MAXENT_ACTOR_ID: a1
    volumes:
      - pki-actor-1:/pki:ro

  actor-2:
    <<: *actor
    environment:
      <<: *actor-env
      MAXENT_ACTOR_ID: a2
    volumes:
      - pki-actor-2:/pki:ro

  actor-3:
    <<: *actor
    profiles: ["more-actors"]
    environment:
      <<: *actor-env
      MAXENT_ACTOR_ID: a3
    volumes:
      - pki-actor-3:/pki:ro

  actor-4:
    <<: *actor
    profiles: ["more-actors"]
    environment:
      <<: *actor-env
      MAXENT_ACTOR_ID: a4
    volumes:
      - pki-actor-4:/pki:ro

  actor-5:
    <<: *actor
    profiles: ["more-actors"]
    environment:
      <<: *actor-env
      MAXENT_ACTOR_ID: a5
    volumes:
      - pki-actor-5:/pki:ro

  actor-6:
    <<: *actor
    profiles: ["more-actors"]
    environment:
      <<: *actor-env
      MAXENT_ACTOR_ID: a6
    volumes:
      - pki-actor-6:/pki:ro

  actor-7:
    <<: *actor
    profiles: ["more-actors"]
    environment:
      <<: *actor-env
      MAXENT_ACTOR_ID: a7
    volumes:
      - pki-actor-7:/pki:ro

  actor-8:
    <<: *actor
    profiles: ["more-actors"]
    environment:
      <<: *actor-env
      MAXENT_ACTOR_ID: a8
    volumes:
      - pki-actor-8:/pki:ro

  # Identical replicas to `--scale` (`--profile shared-cert up -d --scale
  # actor=N`): they share one actor certificate, which the certs service
  # makes only with MAXENT_SHARED_ACTOR_CERT=1. Its holders can speak for
  # each other's ids (never report evaluations): docs/security.md.
  actor:
    <<: *actor
    profiles: ["shared-cert"]
    volumes:
      - pki-actor:/pki:ro

volumes:
  learner-data:
  pki-ca:
  pki-learner:
  pki-actor:
  pki-actor-1:
  pki-actor-2:
  pki-actor-3:
  pki-actor-4:
  pki-actor-5:
  pki-actor-6:
  pki-actor-7:
  pki-actor-8:
