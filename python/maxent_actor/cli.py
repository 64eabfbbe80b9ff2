"""`maxent-actor`: the Python actor's command line (zenoh's shape, as the Rust actor's)."""
import argparse
import logging
import signal
import sys
import threading

from .actor import ActorConfig, run


def parser():
    p = argparse.ArgumentParser(
        prog="maxent-actor",
        description="Step any Gymnasium env for a maxent learner over zenoh (the wire protocol of maxent's Rust actor).",
    )
    p.add_argument("-e", "--connect", action="append", default=[], help="zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("-l", "--listen", action="append", default=[], help="zenoh endpoint to listen on (peer mode; repeatable)")
    p.add_argument("--mode", choices=["client", "peer"], default="client", help="zenoh session mode (default: client; with --tls always client)")
    p.add_argument("--config", help="a zenoh JSON5 configuration file (the flags above override it)")
    p.add_argument("--multicast-scouting", action="store_true", help="enable zenoh's multicast scouting (off: endpoints are explicit)")
    p.add_argument("--tls", help="mutual TLS with the run's credentials in this directory (learner certs --out DIR); endpoints must be tls/...")
    p.add_argument("--run", default="default", help="run name: keys live under maxent/<run>/ (default: default)")
    p.add_argument("--id", help="actor id (default: host name and process id); with --tls, the id of this actor's certificate")
    p.add_argument("--env", required=True, help="a Gymnasium id (Pendulum-v1, Hopper-v5, ...) or module:factory returning a gymnasium Env or VectorEnv")
    p.add_argument("--envs", type=int, default=1, help="envs stepped by this actor, as one gymnasium vector env (default: 1)")
    p.add_argument("--vector", choices=["sync", "async"], default="sync", help="the vector env: sync (one process) or async (a process per env)")
    p.add_argument("--seed", type=int, help="seed (default: the run's seed mixed with a hash of the actor id)")
    p.add_argument("--eval", action="store_true", help="evaluator: one deterministic episode per new policy version, no transitions")
    p.add_argument("--batch-size", type=int, default=64, help="transitions per published batch (default: 64)")
    p.add_argument("--max-unacked", type=int, default=16, help="batches in flight beyond the learner's acknowledgement (default: 16)")
    p.add_argument("--status", help="write the actor's counters here as JSON every second")
    p.add_argument("--max-steps", type=int, help="stop after this many env steps")
    p.add_argument("--max-episodes", type=int, help="stop after this many episodes")
    p.add_argument("--log-every", type=float, default=5.0, help="seconds between progress lines (default: 5)")
    p.add_argument("--relink-after-s", type=float, default=20.0,
                   help="seconds without a word from the learner after which the actor closes its zenoh session and opens a new one (a new zenoh id); 0: never (default: 20)")
    p.add_argument("--import", dest="imports", action="append", default=[], help="import this module first (one that registers your env ids; repeatable)")
    return p


def main(argv=None):
    args = parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s maxent-actor: %(message)s", stream=sys.stderr)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        import importlib
        import os

        # Your env's module, from where you start the actor (as `python -m` would).
        if os.getcwd() not in sys.path:
            sys.path.insert(0, os.getcwd())
        for m in args.imports:
            importlib.import_module(m)
        cfg = ActorConfig(
            env=args.env,
            connect=args.connect,
            listen=args.listen,
            mode=args.mode,
            zenoh_config=args.config,
            tls=args.tls,
            run=args.run,
            id=args.id,
            envs=args.envs,
            vector=args.vector,
            seed=args.seed,
            eval=args.eval,
            batch_size=args.batch_size,
            max_unacked=args.max_unacked,
            status=args.status,
            max_steps=args.max_steps,
            max_episodes=args.max_episodes,
            log_every=args.log_every,
            multicast_scouting=args.multicast_scouting,
            relink_after_s=args.relink_after_s,
        )
        stats = run(cfg, stop)
    except (ValueError, RuntimeError, ImportError, OSError) as e:
        print(f"maxent-actor: {e}", file=sys.stderr)
        return 2
    logging.getLogger("maxent_actor").info("stopped after %d env steps, %d batches sent, %d episodes", stats.env_steps, stats.batches_sent, stats.episodes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
