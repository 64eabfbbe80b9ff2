# maxent as a local cluster: one learner and N actors on one machine.
#
#   scripts/cluster.sh                                   # build the images, then up
#   docker compose -f deploy/compose.yaml up -d --scale actor=4
#   docker-compose -f deploy/compose.yaml up -d --scale actor=4    (Compose v1)
#
# Settings come from the environment or deploy/.env (an example with the
# defaults is committed). The images are made by deploy/build.sh, which
# pulls nothing; `up` only uses them (scripts/cluster.sh passes --no-build).
# The README's "Local cluster" section explains the CPU limits, and its
# "Security" section the credentials: the one-shot `certs` service makes
# them on the first `up` (learner certs), each service mounts only its own,
# and the learner and actors speak mutual TLS with access control.
services:
  certs:
    image: maxent-learner:${MAXENT_TAG:-local}
    entrypoint: ["maxent-certs-entrypoint"]
    # Root, to hand the keys to the services' user (10001) on their volumes.
    user: "0:0"
    environment:
      MAXENT_CERTS_ARGS: ${MAXENT_CERTS_ARGS:-}
      MAXENT_CERTS_ROTATE: ${MAXENT_CERTS_ROTATE:-0}
    volumes:
      - pki-ca:/pki-ca
      - pki-learner:/pki-learner
      - pki-actor:/pki-actor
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

  actor:
    image: maxent-actor:${MAXENT_TAG:-local}
    build:
      context: .
      dockerfile: Dockerfile.actor
      args:
        BASE_IMAGE: ${BASE_IMAGE:-maxent-base:local}
    environment:
      MAXENT_RUN: ${MAXENT_RUN:-cluster}
      MAXENT_ACTOR_ENVS: ${MAXENT_ACTOR_ENVS:-1}
      MAXENT_CONNECT: tls/learner:7447
      MAXENT_TLS: /pki
      MAXENT_ACTOR_ARGS: ${MAXENT_ACTOR_ARGS:-}
    volumes:
      - pki-actor:/pki:ro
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

volumes:
  learner-data:
  pki-ca:
  pki-learner:
  pki-actor:
