"""The house rules (issue 24), checked on the tree: the README's "What runs where" table names
every module and names none that is not there; no module over 450 lines, no app over 200, no
function over 80 (tests and benchmarks aside); no import cycle among dropjax's modules (a
function-local import counts; only ``if TYPE_CHECKING:`` imports are exempt)."""
import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "dropjax"


def _modules():
    out = {}
    for p in sorted(PKG.rglob("*.py")):
        name = ".".join(p.relative_to(ROOT).with_suffix("").parts)
        out[name.removesuffix(".__init__")] = p
    return out


def _imports(tree):
    """Import nodes, skipping ``if TYPE_CHECKING:`` blocks."""
    stack = [tree]
    while stack:
        n = stack.pop()
        if isinstance(n, ast.If) and "TYPE_CHECKING" in ast.dump(n.test):
            stack.extend(n.orelse)
            continue
        if isinstance(n, (ast.Import, ast.ImportFrom)):
            yield n
        stack.extend(ast.iter_child_nodes(n))


def _graph(mods):
    g = {m: set() for m in mods}
    for mod, p in mods.items():
        for node in _imports(ast.parse(p.read_text())):
            if isinstance(node, ast.Import):
                g[mod] |= {a.name for a in node.names if a.name in mods}
                continue
            if node.level:
                base = mod.split(".") if p.name == "__init__.py" else mod.split(".")[:-1]
                base = base[:len(base) - (node.level - 1)]
                tgt = ".".join(base + ([node.module] if node.module else []))
            else:
                tgt = node.module or ""
            for a in node.names:
                sub = f"{tgt}.{a.name}"
                if sub in mods:
                    g[mod].add(sub)
                elif tgt in mods:
                    g[mod].add(tgt)
        g[mod].discard(mod)
    return g


def _cycles(g):
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]

    def visit(v):
        work = [(v, iter(sorted(g[v])))]
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        while work:
            u, it = work[-1]
            w = next(it, None)
            if w is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[u])
                if low[u] == index[u]:
                    comp = []
                    while True:
                        x = stack.pop()
                        on.discard(x)
                        comp.append(x)
                        if x == u:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
            elif w not in index:
                index[w] = low[w] = counter[0]
                counter[0] += 1
                stack.append(w)
                on.add(w)
                work.append((w, iter(sorted(g[w]))))
            elif w in on:
                low[u] = min(low[u], index[w])

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle():
    assert _cycles(_graph(_modules())) == []


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_module_app_and_function_sizes():
    long_mod, long_app, long_fn = [], [], []
    for name, p in _modules().items():
        src = p.read_text()
        n = len(src.splitlines())
        if n > 450:
            long_mod.append((name, n))
        if name.startswith("dropjax.apps.") and n > 200:
            long_app.append((name, n))
        for node in ast.walk(ast.parse(src)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > 80:
                    long_fn.append((name, node.name, length))
    assert (long_mod, long_app, long_fn) == ([], [], [])


def test_readme_layout_table_matches_the_tree():
    text = (ROOT / "README.md").read_text()
    table = text[text.index("## What runs where"):]
    table = table[:table.index("\n\n", table.index("| piece |"))]
    named = set()
    for cell in re.findall(r"`([^`]+)`", table):
        for part in re.split(r"[,\s]+", cell):
            if part.endswith((".py", "/")) and not part.startswith("."):
                named.add(part)
    # a bare file name in a row is relative to the row's folder (e.g. `fit.py` of dropjax/loop/)
    rows = [r for r in table.splitlines() if r.startswith("| ") and "`" in r]
    missing, present = [], set()
    for row in rows:
        folders = [f.rstrip("/") for f in re.findall(r"`(dropjax/[\w/]+/)`", row)] or ["dropjax"]
        for cell in re.findall(r"`([^`]+\.py)`", row):
            # a path from the root, or inside one of the row's folders (at any depth)
            hits = [ROOT / cell] if (ROOT / cell).exists() else [
                q for f in folders for q in (ROOT / f).rglob("*.py")
                if str(q).endswith("/" + cell)]
            if hits:
                present.update(q.resolve() for q in hits)
            else:
                missing.append(cell)
        for f in re.findall(r"`(dropjax/[\w/]+/)`", row):
            if not (ROOT / f).is_dir():
                missing.append(f)
    assert missing == [], f"named in the README's table but not in the tree: {missing}"
    covered_dirs = {(ROOT / d).resolve() for d in named if d.endswith("/")}
    unnamed = [str(p.relative_to(ROOT)) for p in sorted(PKG.glob("*.py"))
               if p.name != "__init__.py" and p.resolve() not in present]
    unnamed += [str(d.relative_to(ROOT)) + "/" for d in sorted(PKG.iterdir())
                if d.is_dir() and (d / "__init__.py").exists() and d.resolve() not in covered_dirs]
    assert unnamed == [], f"in the tree but not in the README's table: {unnamed}"
