"""The codebase's structure, checked on its source: layers, imports, named layouts.

- no import circle among the project's modules (top-level and inner imports alike);
- an import inside a function only of an optional heavy dependency listed in ``arms.core.lazy``;
- ``arms/core`` (the infrastructure) imports nothing above it, ``controllers/`` holds no
  infrastructure, and a scenario loads without MuJoCo;
- every index into a packed array of the compiled loop (parameters, state, network and plant
  arrays) is a position declared by a :class:`arms.core.layout.Packing` or a ``columns`` name,
  never a number written by hand.
"""

from __future__ import annotations

import ast
import importlib
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from arms.core import lazy
from arms.core.jit import hashed_sources
from arms.core.layout import PACKINGS, Field, Layout, LayoutError, Packing, declared_positions, layouts_markdown

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("arms", "controllers")


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = f
    return out


MODULES = _modules()


def _imports(name: str, path: Path):
    """(imported module, inside a function?) of every import statement of module ``name``."""
    tree = ast.parse(path.read_text())
    top = set()
    for node in tree.body:  # module level, also under if/try at module level
        for sub in ast.walk(node) if isinstance(node, ast.If | ast.Try) else [node]:
            top.add(id(sub))
    is_pkg = path.name == "__init__.py"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, id(node) not in top
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = name.split(".") if is_pkg else name.split(".")[:-1]
                parts = parts[: len(parts) - (node.level - 1)]
                base = ".".join([*parts, *([node.module] if node.module else [])])
            for a in node.names:
                sub = f"{base}.{a.name}"
                yield (sub if sub in MODULES else base), id(node) not in top


def _graph():
    edges = set()
    for name, path in MODULES.items():
        for target, _ in _imports(name, path):
            # importing a.b.c runs a and a.b first: depend on the module itself and on its packages
            parts = target.split(".")
            for k in range(1, len(parts) + 1):
                t = ".".join(parts[:k])
                if t in MODULES and t != name and not name.startswith(t + "."):
                    edges.add((name, t))
    return edges


def _circles(edges) -> list[list[str]]:
    names = sorted(MODULES)
    idx = {n: i for i, n in enumerate(names)}
    rows = [idx[a] for a, _ in edges]
    cols = [idx[b] for _, b in edges]
    adj = csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(names), len(names)))
    n, labels = connected_components(adj, directed=True, connection="strong")
    return [[names[i] for i in np.flatnonzero(labels == k)] for k in range(n) if np.sum(labels == k) > 1]


def test_no_import_circle_among_the_project_modules():
    edges = _graph()
    assert len(edges) > 100  # the graph was read
    assert _circles(edges) == []


def test_the_circle_check_finds_a_circle():
    edges = _graph() | {("arms.core.jit", "arms.scenario")}  # scenario -> ... -> jit, and back
    assert any("arms.core.jit" in c and "arms.scenario" in c for c in _circles(edges))


def test_inner_imports_are_only_the_listed_heavy_dependencies():
    bad = []
    for name, path in MODULES.items():
        for target, inner in _imports(name, path):
            if inner and not lazy.allowed(target):
                bad.append(f"{name}: {target}")
    assert bad == [], "imports inside functions that belong at the top (or in arms.core.lazy):\n" + "\n".join(bad)
    assert not lazy.allowed("arms.scenario") and lazy.allowed("mujoco") and lazy.allowed("rerun.blueprint")


def test_the_listed_project_modules_do_import_a_heavy_dependency_at_their_top():
    # a module is listed as imported where used only because it imports a heavy package itself
    for name, heavy in lazy.PROJECT.items():
        tops = [t for t, inner in _imports(name, MODULES[name]) if not inner]
        assert any(t == heavy or t.startswith(heavy + ".") for t in tops) or any(t in lazy.PROJECT for t in tops), name


def test_the_core_imports_nothing_above_it_and_controllers_hold_no_infrastructure():
    for name, path in MODULES.items():
        if name.startswith("arms.core"):
            for target, _ in _imports(name, path):
                assert not target.startswith(("controllers", "arms.")) or target.startswith("arms.core"), (name, target)
    ctrl = {n for n in MODULES if n.startswith("controllers")}
    assert ctrl == {f"controllers{s}" for s in ("", ".ablations", ".baselines", ".graph", ".hysteresis", ".observer",
                                                 ".paper", ".rbf")}  # fmt: skip
    for name, path in MODULES.items():
        if not name.startswith("controllers"):
            continue
        for target, _ in _imports(name, path):
            assert not target.startswith("arms.") or target.startswith("arms.core"), (name, target)


def test_a_scenario_loads_and_its_analytic_plant_builds_without_mujoco():
    code = (
        "import sys; sys.modules['mujoco'] = None\n"
        "import arms\n"
        "from arms.simulate import make_plant\n"
        "scn = arms.load('example2', duration=0.05)\n"
        "plant = make_plant(scn, 'analytic')\n"
        "assert scn.label == 'example2-v1' and plant.kind == 'analytic'\n"
        "assert [m for m in sys.modules if m.startswith('mujoco') and sys.modules[m] is not None] == []\n"
        "print('ok')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-2000:]


# -- named layouts --------------------------------------------------------------------------------
ABI_ARRAYS = {"P", "IP", "S", "dS", "NP", "INP", "NS", "PP", "IPP", "PS"}  # packed by a Packing
SMALL_ARRAYS = {"lead", "lead_sent", "bounds", "flags", "hc", "hp", "table", "acc", "stats", "sent", "recv", "rec"}


def _hand_indices(tree: ast.AST) -> list[str]:
    """Subscripts of the packed arrays whose index is not a declared position (see the module)."""
    bad = []
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name | ast.Attribute)):
            continue
        base = node.value.id if isinstance(node.value, ast.Name) else node.value.attr
        idx = node.slice
        where = f"line {node.lineno}: {ast.unparse(node)}"
        if base in ABI_ARRAYS:
            ok = isinstance(idx, ast.Attribute) and isinstance(idx.value, ast.Name)
            if not ok:
                bad.append(where)
        elif base in SMALL_ARRAYS:
            parts = idx.elts if isinstance(idx, ast.Tuple) else [idx]
            for p in parts:
                if isinstance(p, ast.Slice):
                    continue
                if any(isinstance(s, ast.Constant) and isinstance(s.value, int) for s in ast.walk(p)):
                    bad.append(where)
                    break
    return bad


def _sources():
    for path in [*MODULES.values(), *sorted((ROOT / "benchmarks").glob("*.py"))]:
        yield str(path.relative_to(ROOT)), ast.parse(path.read_text())
    doc = (ROOT / "docs" / "extending.md").read_text()
    for k, block in enumerate(re.findall(r"```python\n(.*?)```", doc, flags=re.S)):
        yield f"docs/extending.md block {k + 1}", ast.parse(block)


def test_no_hand_written_index_into_a_packed_array():
    bad = [f"{src} {b}" for src, tree in _sources() for b in _hand_indices(tree)]
    assert bad == [], "indices written by hand:\n" + "\n".join(bad)


def test_the_index_check_finds_hand_written_offsets():
    code = "def f(P, IP, S, lead, rec):\n    a = P[3]\n    b = IP[HEADER + i]\n    c = S[0:4]\n    d = lead[i, 1]\n"
    code += "    e = rec[i, 3 * n + 1]\n    f = IP[H.N] + lead[i, LEAD.y0]\n"
    found = _hand_indices(ast.parse(code))
    assert len(found) == 5 and not any("H.N" in f for f in found)


def test_every_position_the_kernels_index_with_is_declared():
    # each X.f that indexes a packed array resolves, in its module, to a packing's positions (or named
    # columns) that has the field f: the declaration, not a look-alike
    found = []
    for name, path in MODULES.items():
        tree = ast.parse(path.read_text())
        uses = []
        for node in ast.walk(tree):
            if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name):
                if node.value.id in ABI_ARRAYS | SMALL_ARRAYS:
                    parts = node.slice.elts if isinstance(node.slice, ast.Tuple) else [node.slice]
                    uses += [p for p in parts if isinstance(p, ast.Attribute) and isinstance(p.value, ast.Name)]
            elif isinstance(node, ast.Call) and getattr(node.func, "id", "") in ("part", "item"):
                uses.append(node.args[2])  # part(A, T, X.f): the position of field f
        if uses:
            found.append((importlib.import_module(name), uses))
    declared = {id(p) for p in declared_positions()}  # (after every module declared its own)
    checked = 0
    for mod, uses in found:
        for idx in uses:
            obj = getattr(mod, idx.value.id, None)
            assert id(obj) in declared and idx.attr in obj._fields, f"{mod.__name__}: {ast.unparse(idx)}"
            checked += 1
    assert checked > 100


def test_a_packing_names_what_is_missing_misshaped_or_unknown():
    pack = Packing(
        "test_only",
        dims=("N", "n"),
        header=(Field("flag"),),
        arrays={
            "P": Layout(Field("rho", "n"), Field("eps"), Field("ad", "n", "n")),
            "S": Layout(Field("x", "N", "n"), default=0.0),
        },
        ints=Layout(Field("counts", "N")),
    )
    PACKINGS.remove(pack)  # not one of the project's (docs/layouts.md)
    dims = {"N": 3, "n": 2}
    good = {"rho": [1.0, 2.0], "eps": 0.5, "ad": np.eye(2)}
    built = pack.build(dims, header={"flag": 1}, P=good, IP={"counts": [1, 2, 0]})
    IP = built["IP"]
    H, PF, SF, IF = pack.head, pack.at("P"), pack.at("S"), pack.at("IP")
    assert IP[H.N] == 3 and IP[H.n] == 2 and IP[H.flag] == 1
    P = built["P"]
    np.testing.assert_array_equal(P[IP[PF.rho] : IP[PF.rho + 1]], [1.0, 2.0])
    assert P[IP[PF.eps]] == 0.5
    np.testing.assert_array_equal(P[IP[PF.ad] : IP[PF.ad + 1]].reshape(2, 2), np.eye(2))
    np.testing.assert_array_equal(IP[IP[IF.counts] : IP[IF.counts + 1]], [1, 2, 0])
    assert built["S"].size == 6 and built.views("S")["x"].shape == (3, 2)
    built.views("S")["x"][1, 0] = 7.0  # views, not copies
    assert built["S"][IP[SF.x] + 2] == 7.0
    with pytest.raises(LayoutError, match="no value for field 'eps'"):
        pack.build(dims, header={"flag": 1}, P={"rho": [1.0, 2.0], "ad": np.eye(2)}, IP={"counts": [1, 2, 0]})
    with pytest.raises(LayoutError, match=r"P\.rho: expected shape \(2,\), got \(3,\)"):
        pack.build(dims, header={"flag": 1}, P={**good, "rho": [1.0, 2.0, 3.0]}, IP={"counts": [1, 2, 0]})
    with pytest.raises(LayoutError, match="'rh0' is not a field"):
        pack.build(dims, header={"flag": 1}, P={**good, "rh0": 1.0}, IP={"counts": [1, 2, 0]})
    with pytest.raises(LayoutError, match="no value for header field 'flag'"):
        pack.build(dims, P=good, IP={"counts": [1, 2, 0]})
    with pytest.raises(LayoutError, match="missing"):
        pack.build({"N": 3}, header={"flag": 1}, P=good, IP={"counts": [1, 2, 0]})


def test_a_field_is_taken_from_the_section_by_its_name():
    # the scenario's controller.rho is the field rho of P: the same values, by the same name
    import arms
    from controllers.paper import PF

    res = arms.run("example2", plant="analytic", duration=0.01, controller__rho=[11.0, 17.0], controller__eps=0.02)
    scn = res.scenario
    from arms.simulate import prepare

    prep = prepare(scn, "analytic")
    P, IP = prep.built.P, prep.built.IP
    np.testing.assert_array_equal(P[IP[PF.rho] : IP[PF.rho + 1]], [11.0, 17.0])
    assert P[IP[PF.eps]] == 0.02


def test_the_layouts_doc_is_generated_from_the_declarations():
    importlib.import_module("arms.plants.mujoco_arms")  # declares its packing on import
    text = (ROOT / "docs" / "layouts.md").read_text()
    assert text == layouts_markdown(), "docs/layouts.md is stale: python scripts/schema_docs.py"
    for pack in PACKINGS:
        assert f"### `{pack.name}`" in text


def test_the_compiled_cache_is_keyed_by_the_files_with_compiled_code_or_layouts():
    """numba's cache folder is named by a hash of the files whose text the compiled code depends on:
    every file with a law, an entry point or a layout is in it; the recording (Rerun's
    ``rr.Scalars.columns(...)``, no layout), the command line and the deployment's processes (their
    message layouts live with the laws) are not, so editing them keeps the cache."""
    names = {str(p.relative_to(ROOT)) for p in hashed_sources()}
    for must in ("arms/loop.py", "arms/core/abi.py", "controllers/paper.py", "controllers/hysteresis.py",
                 "arms/deploy/laws.py", "arms/core/layout.py"):  # fmt: skip
        assert must in names, must
    for never in ("arms/recording.py", "arms/cli.py", "arms/api.py", "arms/deploy/transport.py",
                  "arms/deploy/agent.py"):  # fmt: skip
        assert never not in names, never
