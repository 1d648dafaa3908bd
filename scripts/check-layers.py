#!/usr/bin/env python3
"""Check pickcell's module graph: the layers of docs/architecture.md, and no
import cycle between any two modules of the library.

Reads every file under src/ (not main.rs and cli/, which sit on top of
everything), drops comments and `#[cfg(test)]` modules, and takes each
`crate::a::b` and `super::b` path as an edge from the file's module to the
module named. A parent's edges to its own children (their declarations and
re-exports) are not counted; a child that imports its parent is.

Exits 1, naming every edge at fault, when a module imports a layer above its
own or one beside it, or when the graph of modules has a cycle.

    python3 scripts/check-layers.py [--graph]
"""

import os
import re
import sys

# Bottom first. A module may import its own top-level module and any layer
# below its own, nothing else.
LAYERS = [
    ["domain", "stats", "solve", "record"],
    ["arm"],
    ["config"],
    ["link", "vision"],
    ["plot"],
    ["cell"],
    ["sim", "console"],
]
SRC = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src")


def strip(text):
    """Source without comments, string literals and test modules."""
    m = re.search(r"#\[cfg\([^\]]*\btest\b[^\]]*\)\]\s*mod\s+\w+\s*\{", text)
    if m:
        text = text[: m.start()]
    text = re.sub(r"//[^\n]*", "", text)
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    text = re.sub(r'"(?:\\.|[^"\\])*"', '""', text)
    return text


def modules():
    """{module path (tuple): source text} for the library's files."""
    out = {}
    for dirpath, _, files in os.walk(SRC):
        for f in files:
            if not f.endswith(".rs"):
                continue
            rel = os.path.relpath(os.path.join(dirpath, f), SRC)[:-3].split(os.sep)
            if rel[0] in ("main", "cli", "bin"):
                continue
            if rel == ["lib"]:
                continue
            if rel[-1] == "mod":
                rel = rel[:-1]
            with open(os.path.join(dirpath, f), encoding="utf-8") as fh:
                out[tuple(rel)] = strip(fh.read())
    return out


def known(path, mods):
    """The longest prefix of `path` that is a module."""
    for n in range(len(path), 0, -1):
        if tuple(path[:n]) in mods:
            return tuple(path[:n])
    return None


def edges(mods):
    out = set()
    for mod, text in mods.items():
        for m in re.finditer(r"\bcrate((?:::\w+)+)", text):
            target = known(m.group(1).split("::")[1:], mods)
            if target:
                out.add((mod, target))
        # super::x from a file of module a::b::c names a::b::x
        for m in re.finditer(r"\b((?:super::)+)((?:\w+::)*\w+)", text):
            ups = m.group(1).count("super")
            base = list(mod[: len(mod) - ups])
            target = known(base + m.group(2).split("::"), mods)
            if target:
                out.add((mod, target))
        # `use a::b` inside a module file names its own child a
        for m in re.finditer(r"\buse\s+\{?\s*(\w+)::", text):
            child = mod + (m.group(1),)
            if child in mods:
                out.add((mod, child))
    # a parent to its children: declarations and re-exports, not imports
    return {
        (a, b)
        for a, b in out
        if a != b and not (len(b) > len(a) and b[: len(a)] == a)
    }


def layer_of(mod):
    for i, names in enumerate(LAYERS):
        if mod[0] in names:
            return i
    return None


def cycles(nodes, es):
    """One cycle per strongly connected component of more than one module."""
    graph = {n: sorted(b for a, b in es if a == n) for n in nodes}
    index, low, stack, on, comps = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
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
                comps.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for n in sorted(nodes):
        if n not in index:
            visit(n)
    return comps


def name(mod):
    return "::".join(mod)


def main():
    mods = modules()
    es = edges(mods)
    if "--graph" in sys.argv:
        for a, b in sorted(es):
            print(f"{name(a)} -> {name(b)}")
    bad = []
    for mod in sorted(mods):
        if layer_of(mod) is None:
            bad.append(f"src/{name(mod)}: top-level module {mod[0]} is in no layer of scripts/check-layers.py")
    for a, b in sorted(es):
        la, lb = layer_of(a), layer_of(b)
        if a[0] == b[0] or la is None or lb is None:
            continue
        if lb >= la:
            where = "above" if lb > la else "beside"
            bad.append(f"{name(a)} imports {name(b)}, a layer {where} its own")
    for comp in cycles(set(mods), es):
        inner = sorted(f"{name(a)} -> {name(b)}" for a, b in es if a in comp and b in comp)
        bad.append("import cycle among " + ", ".join(name(m) for m in comp) + ": " + "; ".join(inner))
    for line in bad:
        print("check-layers: " + line, file=sys.stderr)
    if bad:
        sys.exit(1)
    print(f"check-layers: {len(mods)} modules, {len(es)} imports, layers kept, no cycle")


if __name__ == "__main__":
    main()
