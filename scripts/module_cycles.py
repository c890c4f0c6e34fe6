#!/usr/bin/env python3
"""Module cycles inside each crate of the workspace: module A uses module B (`crate::b`, `super::b`
from a top-level module) and B uses A. Lists every cycle and exits 1 if there is one.

usage: python3 scripts/module_cycles.py        (run by scripts/test.sh)

A module is a top-level file of a crate's src/ (src/a.rs or src/a/); its tests (`mod tests`) are
left out, since a test module may use whatever it tests.
"""
import os, re, sys

root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
USE = re.compile(r"\bcrate::([a-z_][a-z0-9_]*)")


def code(text):
    # Without comments (a doc link is not a dependency) and without the tests, which sit from
    # `#[cfg(test)]` to the end of each file here.
    i = text.find("#[cfg(test)]")
    text = text if i < 0 else text[:i]
    return re.sub(r"//[^\n]*", "", text)


def crates():
    for top in ("shared", "services"):
        for name in sorted(os.listdir(os.path.join(root, top))):
            src = os.path.join(root, top, name, "src")
            if os.path.isdir(src):
                yield f"{top}/{name}", src


def modules(src):
    mods = {}
    for entry in sorted(os.listdir(src)):
        path = os.path.join(src, entry)
        if entry.endswith(".rs") and entry not in ("lib.rs", "main.rs", "tests.rs"):
            mods[entry[:-3]] = [path]
        elif os.path.isdir(path):
            mods[entry] = [os.path.join(dp, f) for dp, _, fs in os.walk(path) for f in fs if f.endswith(".rs")]
    return mods


def cycles(graph):
    # Tarjan's strongly connected components; a component of more than one module is a cycle.
    index, low, stack, on, out, n = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = n[0]
        n[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


found = 0
for crate, src in crates():
    mods = modules(src)
    graph = {m: set() for m in mods}
    for m, files in mods.items():
        for f in files:
            for used in USE.findall(code(open(f).read())):
                if used in mods and used != m:
                    graph[m].add(used)
    for comp in cycles(graph):
        found += 1
        edges = [f"{a} -> {b}" for a in comp for b in sorted(graph[a]) if b in comp]
        print(f"{crate}: cycle between {', '.join(comp)} ({'; '.join(edges)})")
if found:
    sys.exit(1)
print("module cycles: none")
