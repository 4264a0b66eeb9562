#!/usr/bin/env python3
"""Fails when modules of a crate import each other in a loop.

An edge runs from a module to every module of its crate it names by `crate::` path or as a
sibling by `super::` (comments and unit-test modules aside; a module and its own ancestors or
descendants, which Rust's split `impl` blocks tie together, are not counted). Run from the
repository root; scripts/test.sh runs it.
"""
import re,os,glob,itertools
# nodes: module paths per crate; edges from `use crate::a::b` or `crate::a::` references and `super::x` (sibling)
res=[]
for crate in glob.glob('crates/*/src'):
    files=glob.glob(crate+'/**/*.rs',recursive=True)
    def modpath(f):
        r=os.path.relpath(f,crate)[:-3].split('/')
        if r[-1] in ('mod','lib','main'): r=r[:-1]
        return tuple(r)
    mods={modpath(f):f for f in files}
    edges=set()
    for m,f in mods.items():
        txt=open(f).read()
        txt='\n'.join(l for l in txt.split('\n') if not l.strip().startswith('//'))
        txt=re.sub(r'#\[cfg\(test\)\]\s*mod tests \{.*','',txt,flags=re.S)
        for ref in re.findall(r'crate::([a-z_][a-z_0-9]*(?:::[a-z_][a-z_0-9]*)*)',txt):
            parts=tuple(ref.split('::'))
            # longest prefix that is a module
            for k in range(len(parts),0,-1):
                if parts[:k] in mods:
                    t=parts[:k]
                    if t!=m and not (m[:len(t)]==t) and not (t[:len(m)]==m): edges.add((m,t))
                    break
        for ref in re.findall(r'super::([a-z_][a-z_0-9]*)',txt):
            t=m[:-1]+(ref,)
            if t in mods and t!=m: edges.add((m,t))
    # find cycles via DFS
    import sys
    adj={}
    for a,b in edges: adj.setdefault(a,set()).add(b)
    color={}
    def dfs(u,stack):
        color[u]=1; stack.append(u)
        for v in adj.get(u,()):
            if color.get(v)==1:
                res.append((crate,stack[stack.index(v):]+[v]))
            elif color.get(v) is None: dfs(v,stack)
        stack.pop(); color[u]=2
    for u in list(adj):
        if color.get(u) is None: dfs(u,[])
for c,cy in res: print(c,' -> '.join('::'.join(x) for x in cy))
print('module cycles:', len(res))
raise SystemExit(1 if res else 0)
