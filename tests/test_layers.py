"""The layers of the package, read from its imports (``ast``), and what ``import illusion`` loads.

Rules, one test each:

1. receivers never import producers: no module under ``illusion.receivers`` imports anything
   under ``illusion.producers`` or ``illusion.solvers``;
2. the core (``CORE``) imports no figures, reports, CLI, sweeps, reproduction or benchmarks
   (``FORBIDDEN_IN_CORE``), neither directly nor through a helper module of the package that is
   neither core nor forbidden (``illusion.io``, the package ``__init__``, which is held at run
   time by rule 4);
3. no import cycle among the package's modules (Tarjan's strongly connected components);
4. ``import illusion`` loads no matplotlib, tqdm, dask, pandas, cvxopt or osqp, and
   ``illusion check`` loads no matplotlib (read from ``sys.modules`` in a fresh interpreter).

What counts as an import (the choice, stated once):

- every ``import`` / ``from ... import`` anywhere in a module: at module level, inside a class,
  inside a function (a *lazy* import) and under ``if TYPE_CHECKING:``; also
  ``importlib.import_module("name")`` and ``__import__("name")`` with a literal name. A lazy
  import is not a cycle at import time, but it is one in the design: the cycle that the issue
  names, ``run -> plots -> simulate -> run``, went through lazy imports; and a name imported only
  for the type checker is still a dependency of the code that names it. Each offence says where
  it sits (``at import time``, ``lazy, in f()``, ``under TYPE_CHECKING``) so its owner sees what
  cutting it means;
- relative imports are resolved against the importing module's package;
- ``from P import x`` imports the module ``P.x`` when ``x`` is a submodule of ``P`` (a file of the
  package), else the module ``P`` itself; so ``from illusion import __version__`` is an edge to
  the package ``illusion/__init__.py``, which is a module like any other;
- importing ``P.x`` is an edge to ``P.x`` only, not to the parent packages that Python
  initialises first: that implicit edge would put every package in a cycle with its own
  submodules (``P/__init__.py`` re-exporting ``P.x``), which is Python's ordinary import order,
  not a design cycle. Only an explicit import of a package (``from illusion import __version__``)
  is an edge to it.

Every failure lists each offending import as ``file:line: module imports name (where)``.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
PACKAGE = "illusion"
SHIPPED_SCENARIO = ROOT / "scenarios" / "paper-mpc.toml"

RECEIVERS = "illusion.receivers"
PRODUCERS = ("illusion.producers", "illusion.solvers")

#: The core: the paper's model and its record (those that exist are checked).
CORE = (
    "illusion.world",
    "illusion.receivers",
    "illusion.producers",
    "illusion.solvers",
    "illusion.loop",
    "illusion.run",
    "illusion.config",
    "illusion.istate",
    "illusion.plausibility",
    "illusion.registry",
    "illusion.errors",
    "illusion.detectors",
)

#: What the core never imports: figures, reports, the CLI, sweeps, the paper's reproduction
#: (imported by the CLI only) and the benchmark, inside the package or beside it.
FORBIDDEN_IN_CORE = (
    "illusion.viz",
    "illusion.report",
    "illusion.cli",
    "illusion.sweeps",
    "illusion.reproduce",
    "illusion.bench",
    "illusion.benchmarks",
    "benchmarks",
    "matplotlib",
    "PIL",
    "tqdm",
)

#: What ``import illusion`` never loads (figures, progress bars, dataframes, peer QP solvers).
NOT_LOADED_BY_IMPORT = ("matplotlib", "tqdm", "dask", "pandas", "cvxopt", "osqp")
#: What ``illusion check`` never loads.
NOT_LOADED_BY_CHECK = ("matplotlib",)


# --- reading the imports -----------------------------------------------------------------------


@dataclass(frozen=True)
class Import:
    """One edge: ``module`` (file ``path``, line ``line``) imports ``name``, ``where`` it sits."""

    module: str
    path: str
    line: int
    name: str
    where: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.module} imports {self.name} ({self.where})"


def under(name: str, prefixes: str | Iterable[str]) -> bool:
    """Whether the dotted ``name`` is one of ``prefixes`` or inside one of them."""
    if isinstance(prefixes, str):
        prefixes = (prefixes,)
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def module_files(root: Path, package: str) -> dict[str, Path]:
    """Every module of ``package`` under ``root``: dotted name -> file (``P/__init__.py``: P)."""
    files = {}
    for path in sorted((root / package).rglob("*.py")):
        parts = path.relative_to(root).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        files[".".join(parts)] = path
    return files


def _is_type_checking(test: ast.expr) -> bool:
    """``if TYPE_CHECKING:`` or ``if typing.TYPE_CHECKING:``."""
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _literal_import(call: ast.Call) -> str | None:
    """The literal name of ``importlib.import_module("x")``, ``import_module``, ``__import__``."""
    func = call.func
    named = (isinstance(func, ast.Attribute) and func.attr == "import_module") or (
        isinstance(func, ast.Name) and func.id in ("import_module", "__import__")
    )
    if not (named and call.args):
        return None
    first = call.args[0]
    if isinstance(first, ast.Constant) and isinstance(first.value, str):
        return None if first.value.startswith(".") else first.value
    return None


class _Reader(ast.NodeVisitor):
    """Collects every import of one module, with the scope it sits in."""

    def __init__(self, module: str, path: str, is_package: bool, modules: Iterable[str]) -> None:
        self.module, self.path, self.modules = module, path, set(modules)
        parts = module.split(".")
        self.package = parts if is_package else parts[:-1]
        self.functions: list[str] = []
        self.classes: list[str] = []
        self.type_checking = 0
        self.found: list[Import] = []

    def where(self) -> str:
        if self.functions:
            return f"lazy, in {'.'.join(self.classes + self.functions)}()"
        return "under TYPE_CHECKING" if self.type_checking else "at import time"

    def add(self, node: ast.AST, name: str) -> None:
        self.found.append(Import(self.module, self.path, node.lineno, name, self.where()))

    def base(self, node: ast.ImportFrom) -> str:
        """The module a ``from`` import reads from, relative levels resolved."""
        if node.level == 0:
            return node.module or ""
        keep = len(self.package) - (node.level - 1)
        if keep <= 0:
            raise AssertionError(f"{self.path}:{node.lineno}: relative import beyond the package")
        base = ".".join(self.package[:keep])
        return f"{base}.{node.module}" if node.module else base

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            self.add(node, alias.name)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        base = self.base(node)
        names = []
        for alias in node.names:
            sub = f"{base}.{alias.name}"
            names.append(sub if sub in self.modules else base)
        for name in dict.fromkeys(names):
            self.add(node, name)

    def visit_Call(self, node: ast.Call) -> None:
        name = _literal_import(node)
        if name is not None:
            self.add(node, name)
        self.generic_visit(node)

    def visit_FunctionDef(self, node: ast.FunctionDef | ast.AsyncFunctionDef) -> None:
        self.functions.append(node.name)
        self.generic_visit(node)
        self.functions.pop()

    visit_AsyncFunctionDef = visit_FunctionDef

    def visit_ClassDef(self, node: ast.ClassDef) -> None:
        self.classes.append(node.name)
        self.generic_visit(node)
        self.classes.pop()

    def visit_If(self, node: ast.If) -> None:
        if not _is_type_checking(node.test):
            self.generic_visit(node)
            return
        self.type_checking += 1
        for child in node.body:
            self.visit(child)
        self.type_checking -= 1
        for child in node.orelse:
            self.visit(child)


def read_imports(root: Path, package: str) -> list[Import]:
    """Every import of every module of ``package`` under ``root``, in file and line order."""
    files = module_files(root, package)
    found = []
    for module, path in files.items():
        reader = _Reader(
            module, path.relative_to(root).as_posix(), path.name == "__init__.py", files
        )
        reader.visit(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)))
        found.extend(sorted(reader.found, key=lambda i: i.line))
    return found


def by_module(imports: Iterable[Import]) -> dict[str, list[Import]]:
    """The imports grouped by the importing module."""
    groups: dict[str, list[Import]] = {}
    for i in imports:
        groups.setdefault(i.module, []).append(i)
    return groups


# --- the rules ---------------------------------------------------------------------------------


def receiver_offences(imports: Iterable[Import]) -> list[Import]:
    """Rule 1: every import of a producer or a solver by a receivers module."""
    return [i for i in imports if under(i.module, RECEIVERS) and under(i.name, PRODUCERS)]


def _forbidden_chain(
    first: Import, groups: Mapping[str, list[Import]], modules: set[str]
) -> list[Import] | None:
    """The imports from ``first`` to something forbidden in the core, through helper modules
    (in the package, neither core nor forbidden), or None; depth first, each helper once."""
    stack, seen = [[first]], set()
    while stack:
        chain = stack.pop()
        name = chain[-1].name
        if under(name, FORBIDDEN_IN_CORE):
            return chain
        if name in seen or name not in modules or under(name, CORE):
            continue
        seen.add(name)
        stack.extend([*chain, i] for i in reversed(groups.get(name, [])))
    return None


def core_offences(imports: list[Import], modules: Iterable[str]) -> list[list[Import]]:
    """Rule 2: each core import that reaches figures, reports, CLI, sweeps or benchmarks, as the
    chain of imports from the core module to the forbidden name."""
    groups, modules = by_module(imports), set(modules)
    chains = (_forbidden_chain(i, groups, modules) for i in imports if under(i.module, CORE))
    return [c for c in chains if c is not None]


def import_graph(imports: Iterable[Import], modules: Iterable[str]) -> dict[str, set[str]]:
    """The package's module graph: module -> the package's modules it imports."""
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for i in imports:
        if i.name in graph:
            graph[i.module].add(i.name)
    return graph


def strongly_connected(graph: Mapping[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components of ``graph``, each sorted, in discovery order."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while not component or component[-1] != v:
                component.append(stack.pop())
                on_stack.discard(component[-1])
            components.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return components


def cycles(graph: Mapping[str, set[str]]) -> list[list[str]]:
    """Rule 3: the components with a cycle (two modules or more, or a module importing itself)."""
    return [c for c in strongly_connected(graph) if len(c) > 1 or c[0] in graph[c[0]]]


def shortest_loop(graph: Mapping[str, set[str]], start: str, members: set[str]) -> list[str]:
    """A shortest cycle ``start -> ... -> start`` inside ``members`` (breadth first)."""
    parent: dict[str, str] = {}
    queue = deque([start])
    while queue:
        v = queue.popleft()
        for w in sorted(graph[v] & members):
            if w == start:
                path = [v]
                while path[-1] != start:
                    path.append(parent[path[-1]])
                return [*reversed(path), start]
            if w not in parent:
                parent[w] = v
                queue.append(w)
    raise AssertionError(f"{start} is on no cycle inside {sorted(members)}")


def describe_cycle(
    component: list[str], graph: Mapping[str, set[str]], imports: list[Import]
) -> str:
    """One component: a shortest loop through its first module, then every import inside it."""
    members = set(component)
    loop = " -> ".join(shortest_loop(graph, component[0], members))
    inside = [f"    {i}" for i in imports if i.module in members and i.name in members]
    return "\n".join([f"  cycle among {', '.join(component)}: {loop}", *inside])


# --- what a fresh interpreter loads ------------------------------------------------------------

#: Run ``argv[4]`` in a fresh interpreter and write, for each watched top-level module loaded,
#: the package's frames (``file:line``, innermost first) of the import that first loaded it.
PROBE = """
import json, os, sys, traceback
watched, package, out, code = json.loads(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4]
marker = os.sep + package + os.sep
first = {}

class Witness:
    def find_spec(self, name, path=None, target=None):
        top = name.partition(".")[0]
        if top in watched and top not in first:
            frames = [f for f in traceback.extract_stack() if marker in f.filename]
            first[top] = [
                f"{f.filename[f.filename.rindex(marker) + 1:]}:{f.lineno}" for f in reversed(frames)
            ]
        return None

sys.meta_path.insert(0, Witness())
status = 0
try:
    exec(compile(code, "<probe>", "exec"), {"__name__": "__probe__"})
except SystemExit as exc:
    status = exc.code
except BaseException:
    status = traceback.format_exc()
loaded = {m: first.get(m, []) for m in watched if m in sys.modules}
with open(out, "w") as f:
    json.dump({"loaded": loaded, "status": status}, f)
"""


def loaded_after(
    code: str, watched: Iterable[str], package: str, path: Path, workdir: Path
) -> tuple[dict[str, list[str]], object, str]:
    """Run ``code`` in a fresh interpreter with ``path`` first on its path: the watched modules
    then in ``sys.modules`` (each with the frames that loaded it), the exit status (or the
    traceback of what ``code`` raised) and the output."""
    out = workdir / "probe.json"
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(path), os.environ.get("PYTHONPATH", "")]),
    }
    args = [json.dumps(list(watched)), package, str(out), code]
    proc = subprocess.run(
        [sys.executable, "-c", PROBE, *args],
        capture_output=True,
        text=True,
        timeout=180,
        check=False,
        cwd=workdir,
        env=env,
    )
    if proc.returncode != 0 or not out.exists():
        raise AssertionError(f"the probe failed ({proc.returncode}):\n{proc.stdout}{proc.stderr}")
    result = json.loads(out.read_text(encoding="utf-8"))
    return result["loaded"], result["status"], proc.stdout + proc.stderr


def describe_run(what: str, status: object, output: str, loaded: Mapping[str, list[str]]) -> str:
    """How ``what`` ended, and each watched module it loaded with the package's import chain
    that loaded it (innermost first)."""
    lines = (
        [] if status == 0 else [f"{what} failed (exit status or traceback):", f"{status}{output}"]
    )
    lines += [f"{what} loads:"] if loaded else []
    lines += [
        f"  {m}, loaded by {' <- '.join(f) or '(no frame of the package)'}"
        for m, f in loaded.items()
    ]
    return "\n".join(lines)


# --- the package's own layers ------------------------------------------------------------------


@pytest.fixture(scope="module")
def modules() -> dict[str, Path]:
    files = module_files(SRC, PACKAGE)
    if PACKAGE not in files:
        raise AssertionError(f"no package {PACKAGE} under {SRC}")
    return files


@pytest.fixture(scope="module")
def imports(modules) -> list[Import]:
    return read_imports(SRC, PACKAGE)


def test_receivers_never_import_producers(modules, imports):
    receivers = [m for m in modules if under(m, RECEIVERS)]
    assert receivers, f"no module under {RECEIVERS}"
    offences = receiver_offences(imports)
    assert not offences, "receivers import producers or solvers:\n" + "\n".join(
        f"  {i}" for i in offences
    )


def test_core_imports_no_figures_reports_cli_sweeps_or_benchmarks(modules, imports):
    assert [m for m in modules if under(m, CORE)], "no core module found"
    chains = core_offences(imports, modules)
    assert not chains, (
        "the core imports figures, reports, CLI, sweeps or benchmarks:\n"
        + "\n".join("  " + "\n    then ".join(str(i) for i in chain) for chain in chains)
    )


def test_no_import_cycle(modules, imports):
    graph = import_graph(imports, modules)
    found = cycles(graph)
    assert not found, f"{len(found)} import cycle(s) among the package's modules:\n" + "\n".join(
        describe_cycle(c, graph, imports) for c in found
    )


def test_import_illusion_loads_no_matplotlib_nor_optional_back_ends(tmp_path):
    loaded, status, output = loaded_after(
        "import illusion", NOT_LOADED_BY_IMPORT, PACKAGE, SRC, tmp_path
    )
    assert status == 0 and not loaded, describe_run("`import illusion`", status, output, loaded)


def test_illusion_check_loads_no_matplotlib(tmp_path):
    assert SHIPPED_SCENARIO.is_file(), SHIPPED_SCENARIO
    argv = ["check", str(SHIPPED_SCENARIO)]
    code = f"from illusion.cli import main\nraise SystemExit(main({argv!r}))"
    loaded, status, output = loaded_after(code, NOT_LOADED_BY_CHECK, PACKAGE, SRC, tmp_path)
    what = f"`illusion check {SHIPPED_SCENARIO.name}`"
    assert status == 0 and not loaded, describe_run(what, status, output, loaded)


# --- the reading code itself, on tiny packages, so that each rule can fail -------------------


def write_package(root: Path, files: Mapping[str, str]) -> Path:
    """Write ``{relative path: source}`` under ``root`` (each folder gets its ``__init__.py``)."""
    for rel, source in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(source, encoding="utf-8")
    for folder in {(root / rel).parent for rel in files}:
        (folder / "__init__.py").touch()
    return root


def edges(imports: Iterable[Import]) -> list[tuple[str, int, str, str]]:
    return [(i.module, i.line, i.name, i.where) for i in imports]


def test_reader_resolves_relative_submodule_lazy_and_literal_imports(tmp_path):
    write_package(
        tmp_path,
        {
            "illusion/__init__.py": "from illusion.a import x\n__version__ = '0'\n",
            "illusion/a.py": (
                "from illusion import __version__, b\n"
                "from . import c as renamed\n"
                "from .world.w import y\n"
                "class K:\n"
                "    def m(self):\n"
                "        import matplotlib.pyplot\n"
            ),
            "illusion/b.py": (
                "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .a import x\n"
            ),
            "illusion/c.py": "import importlib\nq = importlib.import_module('illusion.b')\n",
            "illusion/world/w.py": "from .. import a\nfrom ..world import *\nfrom . import v\n",
            "illusion/world/v.py": "",
        },
    )
    found = edges(read_imports(tmp_path, "illusion"))
    now = "at import time"
    assert found == [
        ("illusion", 1, "illusion.a", now),
        ("illusion.a", 1, "illusion", now),
        ("illusion.a", 1, "illusion.b", now),
        ("illusion.a", 2, "illusion.c", now),
        ("illusion.a", 3, "illusion.world.w", now),
        ("illusion.a", 6, "matplotlib.pyplot", "lazy, in K.m()"),
        ("illusion.b", 1, "typing", now),
        ("illusion.b", 3, "illusion.a", "under TYPE_CHECKING"),
        ("illusion.c", 1, "importlib", now),
        ("illusion.c", 2, "illusion.b", now),
        ("illusion.world.w", 1, "illusion.a", now),
        ("illusion.world.w", 2, "illusion.world", now),
        ("illusion.world.w", 3, "illusion.world.v", now),
    ]


def test_cycle_rule_reports_two_modules_importing_each_other(tmp_path):
    write_package(
        tmp_path,
        {
            "illusion/a.py": "from . import b\n",
            "illusion/b.py": "def f():\n    import illusion.a\n",
            "illusion/c.py": "import illusion.a\n",
        },
    )
    imports = read_imports(tmp_path, "illusion")
    graph = import_graph(imports, module_files(tmp_path, "illusion"))
    found = cycles(graph)
    assert found == [["illusion.a", "illusion.b"]]
    text = describe_cycle(found[0], graph, imports)
    assert "illusion.a -> illusion.b -> illusion.a" in text
    assert "illusion/a.py:1: illusion.a imports illusion.b (at import time)" in text
    assert "illusion/b.py:2: illusion.b imports illusion.a (lazy, in f())" in text
    assert "illusion.c" not in text


def test_cycle_rule_counts_the_package_init_and_not_its_implicit_parents(tmp_path):
    write_package(
        tmp_path,
        {
            "illusion/__init__.py": "from illusion.run import Run\n",
            "illusion/run.py": "from illusion.viz import plots\nRun = 1\n",
            "illusion/viz/plots.py": "from illusion import __version__\n",
            "illusion/world/w.py": "",
            "illusion/world/__init__.py": "from illusion.world.w import *\n",
        },
    )
    graph = import_graph(read_imports(tmp_path, "illusion"), module_files(tmp_path, "illusion"))
    # w's package initialises first and re-exports w: Python's order, no cycle.
    assert cycles(graph) == [["illusion", "illusion.run", "illusion.viz.plots"]]
    assert shortest_loop(graph, "illusion", set(cycles(graph)[0])) == [
        "illusion",
        "illusion.run",
        "illusion.viz.plots",
        "illusion",
    ]


def test_cycle_rule_reports_a_module_importing_itself(tmp_path):
    write_package(tmp_path, {"illusion/a.py": "def f():\n    from illusion import a\n"})
    graph = import_graph(read_imports(tmp_path, "illusion"), module_files(tmp_path, "illusion"))
    assert cycles(graph) == [["illusion.a"]]
    assert strongly_connected({"p": {"q"}, "q": {"r"}, "r": {"q"}}) == [["q", "r"], ["p"]]


def test_receiver_rule_reports_producers_and_solvers(tmp_path):
    write_package(
        tmp_path,
        {
            "illusion/receivers/gate.py": (
                "from ..world import sensing\n"
                "from ..producers.mpc import MPC\n"
                "def f():\n"
                "    import illusion.solvers.qp\n"
            ),
            "illusion/receivers/__init__.py": "from illusion import producers\n",
            "illusion/world/sensing.py": "from illusion.producers import mpc\n",
            "illusion/producers/mpc.py": "from illusion.receivers import gate\n",
            "illusion/solvers/qp.py": "",
        },
    )
    offences = receiver_offences(read_imports(tmp_path, "illusion"))
    assert [str(i) for i in offences] == [
        "illusion/receivers/__init__.py:1: illusion.receivers imports illusion.producers"
        " (at import time)",
        "illusion/receivers/gate.py:2: illusion.receivers.gate imports illusion.producers.mpc"
        " (at import time)",
        "illusion/receivers/gate.py:4: illusion.receivers.gate imports illusion.solvers.qp"
        " (lazy, in f())",
    ]


def test_core_rule_reports_figures_directly_and_through_a_helper(tmp_path):
    write_package(
        tmp_path,
        {
            "illusion/world/w.py": "def draw():\n    import matplotlib.pyplot as plt\n",
            "illusion/loop.py": "from illusion import helper\nfrom illusion.run import Run\n",
            "illusion/helper.py": "import json\nfrom illusion import deeper\n",
            "illusion/deeper.py": "from tqdm import tqdm\n",
            "illusion/run.py": "from illusion.cli import main\nRun = 1\n",
            "illusion/cli/__init__.py": "import matplotlib\nfrom illusion.reproduce import x\n",
            "illusion/viz/plots.py": "import matplotlib\nfrom illusion.loop import Run\n",
            "illusion/config/scenario.py": "import benchmarks.suite\nfrom illusion import viz\n",
        },
    )
    imports = read_imports(tmp_path, "illusion")
    chains = core_offences(imports, module_files(tmp_path, "illusion"))
    assert [[str(i) for i in chain] for chain in chains] == [
        [
            "illusion/config/scenario.py:1: illusion.config.scenario imports benchmarks.suite"
            " (at import time)"
        ],
        [
            "illusion/config/scenario.py:2: illusion.config.scenario imports illusion.viz"
            " (at import time)"
        ],
        [
            "illusion/loop.py:1: illusion.loop imports illusion.helper (at import time)",
            "illusion/helper.py:2: illusion.helper imports illusion.deeper (at import time)",
            "illusion/deeper.py:1: illusion.deeper imports tqdm (at import time)",
        ],
        ["illusion/run.py:1: illusion.run imports illusion.cli (at import time)"],
        ["illusion/world/w.py:2: illusion.world.w imports matplotlib.pyplot (lazy, in draw())"],
    ]


def test_probe_names_what_an_import_loads_and_which_line_loaded_it(tmp_path):
    write_package(
        tmp_path,
        {
            "toy/__init__.py": "from toy import inner\n",
            "toy/inner.py": "import heavy\ndef later():\n    import lazy\n",
            "heavy.py": "",
            "lazy.py": "",
        },
    )
    loaded, status, _ = loaded_after("import toy", ["heavy", "lazy"], "toy", tmp_path, tmp_path)
    assert (loaded, status) == ({"heavy": ["toy/inner.py:1", "toy/__init__.py:1"]}, 0)
    loaded, status, _ = loaded_after(
        "import toy.inner\ntoy.inner.later()\nraise SystemExit(3)",
        ["lazy"],
        "toy",
        tmp_path,
        tmp_path,
    )
    assert (loaded, status) == ({"lazy": ["toy/inner.py:3"]}, 3)
