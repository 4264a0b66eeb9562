#!/usr/bin/env python3
"""Fails when modules of a crate import each other in a loop.

A module's edges: to every module of its crate it names by a `crate::` path or as a sibling
by `super::`, and to each of its own child modules (a parent holds its children: it declares
them and re-exports what they define). A path that reaches the module again, or one of its
ancestors, is a loop: `trainer::evaluate -> policy -> trainer` is one, since `trainer` holds
`evaluate`. A name in the crate root (`crate::Item`, or `super::item` in a top-level module;
the root is `lib.rs` or `main.rs`)
is an edge to the root, which holds every module: a module that uses a helper or a re-export
of the root imports back up. A child's own `super::` items are not edges (Rust's split `impl`
blocks tie a child to its parent). Comments and `#[cfg(test)]` modules are left out, each
test module only (its braces matched), so code after one is still read.

Run from the repository root (scripts/test.sh runs it); `--self-test` checks the checker on
planted loops and on trees without one.
"""
import glob
import os
import re
import sys
import tempfile


def strip_tests(txt):
    """`txt` without its `#[cfg(test)] mod NAME { ... }` blocks (braces matched)."""
    out, i = [], 0
    pat = re.compile(r'#\[cfg\(test\)\]\s*(?:pub(?:\([a-z]+\))?\s+)?mod\s+\w+\s*\{')
    while True:
        m = pat.search(txt, i)
        if not m:
            out.append(txt[i:])
            return ''.join(out)
        out.append(txt[i:m.start()])
        depth, j = 1, m.end()
        while j < len(txt) and depth:
            depth += {'{': 1, '}': -1}.get(txt[j], 0)
            j += 1
        i = j


def strip_comments(txt):
    txt = re.sub(r'/\*.*?\*/', '', txt, flags=re.S)
    return '\n'.join(l.split('//')[0] if '"' not in l else (l if not l.strip().startswith('//') else '')
                     for l in txt.split('\n'))


def crate_cycles(src):
    files = glob.glob(os.path.join(src, '**', '*.rs'), recursive=True)

    def modpath(f):
        r = os.path.relpath(f, src)[:-3].split(os.sep)
        if r[-1] in ('mod', 'lib', 'main'):
            r = r[:-1]
        return tuple(r)

    mods = {modpath(f): f for f in files}
    edges = set()
    for m in mods:
        if m and m[:-1] in mods:
            edges.add((m[:-1], m))  # a parent holds its child
    for m, f in mods.items():
        txt = strip_tests(strip_comments(open(f).read()))
        # `use crate::{a::X, B}` as `crate::a::X crate::B` (one level of braces).
        txt = re.sub(r'\b(crate|super)::\{([^{}]*)\}',
                     lambda g: ' '.join(f'{g.group(1)}::{p.strip()}' for p in g.group(2).split(',')
                                        if p.strip()), txt)
        for ref in re.findall(r'crate::([A-Za-z_][A-Za-z_0-9]*(?:::[A-Za-z_][A-Za-z_0-9]*)*)', txt):
            parts = tuple(ref.split('::'))
            for k in range(len(parts), -1, -1):
                if parts[:k] in mods:
                    t = parts[:k]
                    # An ancestor's items are a split impl's, except the root's.
                    if t != m and (t == () or m[:len(t)] != t):
                        edges.add((m, t))
                    break
        for ref in re.findall(r'super::([A-Za-z_][A-Za-z_0-9]*)', txt):
            t = m[:-1] + (ref,)
            if t in mods and t != m:
                edges.add((m, t))
            elif len(m) == 1 and t not in mods:
                edges.add((m, ()))  # a top-level module's `super::item` is the root's
    adj = {}
    for a, b in edges:
        adj.setdefault(a, set()).add(b)
    cycles, color = [], {}

    def dfs(u, stack):
        color[u] = 1
        stack.append(u)
        for v in sorted(adj.get(u, ())):
            if color.get(v) == 1:
                cycles.append(stack[stack.index(v):] + [v])
            elif color.get(v) is None:
                dfs(v, stack)
        stack.pop()
        color[u] = 2

    for u in sorted(adj):
        if color.get(u) is None:
            dfs(u, [])
    return cycles


def name(m):
    return '::'.join(m) or 'crate'


def check(root):
    found = []
    for src in sorted(glob.glob(os.path.join(root, 'crates', '*', 'src'))) + [os.path.join(root, 'python', 'src')]:
        if os.path.isdir(src):
            found += [(src, c) for c in crate_cycles(src)]
    return found


def self_test():
    def tree(files):
        d = tempfile.mkdtemp()
        for p, body in files.items():
            path = os.path.join(d, 'crates', 'x', 'src', p)
            os.makedirs(os.path.dirname(path), exist_ok=True)
            open(path, 'w').write(body)
        return d
    # The agent's old loop: a child imports a module that imports the child's parent.
    planted = tree({
        'lib.rs': 'pub mod policy;\npub mod trainer;\n',
        'trainer/mod.rs': 'mod evaluate;\npub struct Meta;\n',
        'trainer/evaluate.rs': 'use super::Meta;\nuse crate::policy::Greedy;\n',
        'policy.rs': 'use crate::trainer::Meta;\npub struct Greedy;\n',
    })
    assert len(check(planted)) == 1, check(planted)
    # Braced imports count too: a module importing its parent's re-exports from the root.
    braced = tree({
        'lib.rs': 'pub mod files;\npub use files::Dir;\npub struct Frame;\n',
        'files.rs': 'use crate::{Frame, error::E};\npub struct Dir;\n',
        'error.rs': 'pub struct E;\n',
    })
    assert len(check(braced)) == 1, check(braced)
    # A module using a helper of the crate root imports back up.
    helper = tree({
        'main.rs': 'mod train;\nfn helper() {}\n',
        'train.rs': 'fn f() { crate::helper(); }\n',
    })
    assert len(check(helper)) == 1, check(helper)
    # So is it by `super::` from a top-level module.
    helper_super = tree({
        'main.rs': 'mod train;\nfn helper() {}\n',
        'train.rs': 'use super::helper;\n',
    })
    assert len(check(helper_super)) == 1, check(helper_super)
    # A loop after a test module is still seen.
    after = tree({
        'lib.rs': 'mod a;\nmod b;\n',
        'a.rs': '#[cfg(test)]\nmod tests {\n fn t() {}\n}\nuse crate::b::Y;\npub struct X;\n',
        'b.rs': 'use crate::a::X;\npub struct Y;\n',
    })
    assert len(check(after)) == 1, check(after)
    # Split impls, sibling imports and imports that run down are no loop.
    clean = tree({
        'lib.rs': 'mod a;\nmod b;\npub use a::X;\n',
        'a/mod.rs': 'mod step;\npub struct X;\nuse crate::b::Y;\n',
        'a/step.rs': 'use super::X;\nuse crate::b::Y;\nimpl X {}\n',
        'b.rs': 'pub struct Y;\n#[cfg(test)]\nmod tests {\n use crate::a::X;\n}\n',
    })
    assert check(clean) == [], check(clean)
    print('self-test: planted loops found, clean trees pass')


if __name__ == '__main__':
    if '--self-test' in sys.argv:
        self_test()
        raise SystemExit(0)
    res = check('.')
    for src, cy in res:
        print(src, ' -> '.join(name(x) for x in cy))
    print('module cycles:', len(res))
    raise SystemExit(1 if res else 0)
