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


def cpuinfo():
    """The first processor's fields of /proc/cpuinfo ({} where it cannot be read)."""
    fields = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                fields.setdefault(key.strip(), value.strip())
    except OSError:
        pass
    return fields


def cpu_model(fields=None):
    """The CPU's model name as /proc/cpuinfo gives it ("?" where there is none)."""
    return (cpuinfo() if fields is None else fields).get("model name", "?")


def cpu_id(fields=None):
    """The CPU's vendor, family, model and stepping, as the learner's provenance
    writes them ("AuthenticAMD family 26 model 2 stepping 1"; "unknown" where
    /proc/cpuinfo does not say): a VM's model name alone ("AMD EPYC") does not
    tell a Zen 3 from a Zen 5."""
    fields = cpuinfo() if fields is None else fields
    if not all(k in fields for k in ("vendor_id", "cpu family", "model")):
        return "unknown"
    stepping = f" stepping {fields['stepping']}" if "stepping" in fields else ""
    return f"{fields['vendor_id']} family {fields['cpu family']} model {fields['model']}{stepping}"


def read_json(path):
    """A status file's JSON, or None while it is absent or half-written."""
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None
