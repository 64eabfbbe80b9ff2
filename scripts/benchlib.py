"""What the benchmark scripts share (bench-scaling.py, bench-python-actor.py, peer-cleanrl.py).

Imported by the scripts beside it (`scripts/` is first on `sys.path` when one
of them runs).
"""
import json
import os
import socket

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The binaries: target/release, or MAXENT_BIN_DIR (e.g. another build to compare with).
BIN = os.environ.get("MAXENT_BIN_DIR") or os.path.join(ROOT, "target", "release")


def free_port():
    """A loopback TCP port free at the time of asking."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def cpu_model():
    """The CPU's model name as /proc/cpuinfo gives it ("?" where there is none)."""
    try:
        with open("/proc/cpuinfo") as f:
            return next((l.split(":", 1)[1].strip() for l in f if l.startswith("model name")), "?")
    except OSError:
        return "?"


def read_json(path):
    """A status file's JSON, or None while it is absent or half-written."""
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None
