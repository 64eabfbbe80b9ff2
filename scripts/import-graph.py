#!/usr/bin/env python3
"""The module import graph of maxent's crates, and its circles.

    scripts/import-graph.py [--dot] [CRATE_DIR ...]   (default: every crate of the workspace)

For each crate, an edge A -> B for every `crate::B` (or `super::B`, or a
`use B::` of a sibling module declared in the same file tree) that module A
names; a module's own children count as part of it (`candle/sac_v2.rs` is
`candle::sac_v2`, and an edge to `candle::mlp` from it stays inside
`candle`). Also the crate graph (which maxent crate depends on which, from
Cargo.toml). Prints each crate's strongly connected components of more
than one module (import circles) and exits 1 if there is one, or if the
learner crate depends on the actor crate. A reading aid and a check, not a
compiler: it reads paths textually.
"""
import os, re, sys, tomllib

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))

def modules(src):
    mods = {}
    for dp, _, fs in os.walk(src):
        for f in fs:
            if not f.endswith(".rs"):
                continue
            rel = os.path.relpath(os.path.join(dp, f), src)[:-3].split(os.sep)
            if rel[-1] in ("lib", "main", "mod"):
                rel = rel[:-1]
            if rel and rel[0] == "bin":
                continue
            mods["::".join(rel)] = os.path.join(dp, f)
    return mods

def strip_tests(text):
    # Test modules may name anything (oracles, fixtures): only the library's own arrows count.
    i = text.find("#[cfg(test)]\nmod tests")
    return text if i < 0 else text[:i]

def edges(src):
    mods = modules(src)
    names = set(mods)
    out = {m: set() for m in mods}
    for m, path in mods.items():
        text = strip_tests(open(path, encoding="utf-8").read())
        text = re.sub(r"//[^\n]*", "", text)
        parent = m.rsplit("::", 1)[0] if "::" in m else ""
        refs = set()
        for mm in re.finditer(r"\bcrate::((?:\w+::)*\w+)", text):
            refs.add(mm.group(1))
        for mm in re.finditer(r"\bsuper::((?:\w+::)*\w+)", text):
            refs.add((parent + "::" if parent else "") + mm.group(1))
        for r in refs:
            parts = r.split("::")
            # The longest module path the reference starts with.
            target = None
            for k in range(len(parts), 0, -1):
                cand = "::".join(parts[:k])
                if cand in names:
                    target = cand
                    break
            if target is None or target == m:
                continue
            # Group by top-level module: candle::mlp -> candle.
            a, b = m.split("::")[0], target.split("::")[0]
            if a and b and a != b:
                out.setdefault(a, set()).add(b)
    top = {}
    for a, bs in out.items():
        a0 = a.split("::")[0]
        if a0:
            top.setdefault(a0, set()).update(x for x in bs if x != a0)
    return top

def sccs(g):
    index, low, stack, on, res, i = {}, {}, [], set(), [], [0]
    def visit(v):
        index[v] = low[v] = i[0]; i[0] += 1; stack.append(v); on.add(v)
        for w in sorted(g.get(v, ())):
            if w not in index:
                visit(w); low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop(); on.discard(w); comp.append(w)
                if w == v:
                    break
            res.append(sorted(comp))
    sys.setrecursionlimit(10000)
    for v in sorted(g):
        if v not in index:
            visit(v)
    return [c for c in res if len(c) > 1]

def crate_deps():
    ws = tomllib.load(open(os.path.join(ROOT, "Cargo.toml"), "rb"))
    deps = {}
    for member in ws["workspace"]["members"]:
        c = tomllib.load(open(os.path.join(ROOT, member, "Cargo.toml"), "rb"))
        name = c["package"]["name"]
        deps[name] = sorted(d for d in c.get("dependencies", {}) if d.startswith("maxent-"))
    return deps

def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    dot = "--dot" in sys.argv
    crates = args or ["proto", "env", "net", "actor", "learner"]
    bad = False
    deps = crate_deps()
    print("crates:")
    for c, ds in deps.items():
        print(f"  {c} -> {', '.join(ds) or '(none)'}")
    if "maxent-actor" in deps.get("maxent-learner", []):
        print("  CIRCLE-PRONE: the learner depends on the actor crate")
        bad = True
    for c in crates:
        src = os.path.join(ROOT, c, "src")
        if not os.path.isdir(src):
            continue
        g = edges(src)
        if dot:
            print(f"digraph {c} {{")
            for a in sorted(g):
                for b in sorted(g[a]):
                    print(f'  "{a}" -> "{b}";')
            print("}")
        circles = sccs(g)
        n = sum(len(v) for v in g.values())
        print(f"{c}: {len(g)} modules, {n} arrows, " + (f"{len(circles)} circle(s): " + "; ".join(" <-> ".join(x) for x in circles) if circles else "no circle"))
        bad |= bool(circles)
    sys.exit(1 if bad else 0)

main()
