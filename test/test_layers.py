"""
The package's import graph runs one way: lower layers never import higher ones.

Every module of ``lie_regulator_ros`` is parsed with :mod:`ast` (nothing is imported), and
every import statement counts, wherever it is (module level, function body, ``try``,
``if``), so an import moved into a function cannot hide an edge. Each module is mapped to a
layer by :data:`LAYERS` (bottom first, as docs/architecture.md draws them); a module may
import its own layer and the layers below it. The tests assert:

* every module has a layer (a new package must be placed explicitly);
* no import runs up the layers (the message names the edge, its file and line);
* the layer graph has no cycle, and no two modules import each other through any chain;
* the layers below the nodes import no ROS package at module level (they work without a
  ROS installation; the few functions that convert to rclpy objects import it);
* an import inside a function defers an optional, heavy dependency (rclpy and the ROS
  packages, matplotlib, or a package module that loads them); everything else is
  imported at the top of the module, where a reader sees it.

:data:`ALLOWED` names the known exceptions, each with the checks it exempts and why.
"""

import ast
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterable, List, Optional, Sequence, Set, Tuple

import pytest

PACKAGE = 'lie_regulator_ros'
ROOT = Path(__file__).resolve().parents[1] / PACKAGE

#: Layers, bottom first: (name, module prefixes relative to the package). '' is the
#: package's own __init__ (a docstring). The longest matching prefix decides.
LAYERS: Tuple[Tuple[str, Tuple[str, ...]], ...] = (
    ('lie', ('', 'lie')),
    ('control', ('control',)),
    ('config', ('config', 'argtypes', 'scenario_files')),
    ('sim', ('sim',)),
    ('bag', ('bag',)),
    ('nodes', ('nodes',)),
    ('tools', ('tools',)),
    ('cli', ('cli',)),
)

#: Top-level names of ROS 2 packages (rclpy, the rosidl message packages, ament).
ROS_PACKAGES = frozenset({
    'ament_index_python', 'builtin_interfaces', 'geometry_msgs', 'nav_msgs',
    'rcl_interfaces', 'rclpy', 'rosgraph_msgs', 'rosidl_runtime_py', 'sensor_msgs',
    'std_msgs', 'diagnostic_msgs', 'type_description_interfaces'})
#: Third-party modules that may be imported inside a function: optional or heavy.
LAZY_OK = ROS_PACKAGES | {'matplotlib', 'distributed', 'dask'}
#: The layers that must import without ROS.
ROS_FREE = ('lie', 'control', 'config', 'sim', 'bag')


@dataclass(frozen=True)
class Allowance:
    """A named exception: these imports are exempt from these checks, for this reason."""

    name: str
    checks: Tuple[str, ...]
    edges: Tuple[Tuple[str, str], ...]
    reason: str


#: Known exceptions, all in modules other engineers are changing. checks: 'upward',
#: 'cycle', 'lazy' (the test each entry exempts). An entry that matches no import any
#: more fails test_allow_list_is_current, so the list cannot go stale.
ALLOWED: Tuple[Allowance, ...] = ()


def allowed(check: str, source: str, target: str) -> bool:
    """Return True if an :data:`ALLOWED` entry exempts this import from `check`."""
    return any(check in a.checks and (source, target) in a.edges for a in ALLOWED)


@dataclass(frozen=True)
class Edge:
    """One import statement of one module (``target`` a package module)."""

    source: str
    target: str
    line: int
    statement: str
    in_function: Optional[str]

    def where(self) -> str:
        """Return ``path:line`` (and the enclosing function) for messages."""
        path = module_path(self.source).relative_to(ROOT.parent)
        inside = f' in {self.in_function}()' if self.in_function else ''
        return f'{path}:{self.line}{inside}: {self.statement}'


def module_path(name: str) -> Path:
    """Return the source file of module ``name`` (a package's ``__init__.py``)."""
    parts = name.split('.')[1:]
    path = ROOT.joinpath(*parts)
    if (path / '__init__.py').is_file():
        return path / '__init__.py'
    for suffix in ('.py', '.c'):
        if path.with_suffix(suffix).is_file():
            return path.with_suffix(suffix)
    raise KeyError(name)


def modules() -> Dict[str, Path]:
    """Return {dotted module name: file} for every module of the package (and C sources)."""
    found: Dict[str, Path] = {}
    for path in sorted(ROOT.rglob('*')):
        if path.suffix not in ('.py', '.c') or '__pycache__' in path.parts:
            continue
        parts = list(path.relative_to(ROOT.parent).with_suffix('').parts)
        if parts[-1] == '__init__':
            parts.pop()
        found['.'.join(parts)] = path
    return found


def layer_of(module: str) -> Optional[str]:
    """Return the layer of a package module (None if no prefix matches)."""
    relative = module[len(PACKAGE) + 1:] if module != PACKAGE else ''
    best: Optional[Tuple[int, str]] = None
    for name, prefixes in LAYERS:
        for prefix in prefixes:
            if relative == prefix or (prefix and relative.startswith(prefix + '.')) or (
                    not prefix and not relative):
                length = len(prefix) + 1
                if best is None or length > best[0]:
                    best = (length, name)
    return best[1] if best else None


LAYER_INDEX = {name: i for i, (name, _) in enumerate(LAYERS)}


class _Visitor(ast.NodeVisitor):
    """Collect (statement node, enclosing function name or None) for every import."""

    def __init__(self) -> None:
        self.found: List[Tuple[ast.stmt, Optional[str]]] = []
        self._function: List[str] = []

    def _scope(self, node: ast.AST) -> None:
        self._function.append(getattr(node, 'name', '<lambda>'))
        self.generic_visit(node)
        self._function.pop()

    visit_FunctionDef = _scope
    visit_AsyncFunctionDef = _scope
    visit_Lambda = _scope

    def visit_Import(self, node: ast.Import) -> None:
        self.found.append((node, self._function[-1] if self._function else None))

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        self.found.append((node, self._function[-1] if self._function else None))


def imports_of(name: str, path: Path) -> List[Tuple[ast.stmt, Optional[str]]]:
    """Return every import statement of one Python module with its enclosing function."""
    if path.suffix != '.py':
        return []
    visitor = _Visitor()
    visitor.visit(ast.parse(path.read_text(), filename=str(path)))
    return visitor.found


def _absolute(name: str, path: Path, node: ast.ImportFrom) -> str:
    """Resolve the module of a (possibly relative) ``from ... import``."""
    if not node.level:
        return node.module or ''
    package = name.split('.') if path.name == '__init__.py' else name.split('.')[:-1]
    base = package[:len(package) - node.level + 1]
    return '.'.join(base + ([node.module] if node.module else []))


def _targets(name: str, path: Path, node: ast.stmt, known: Set[str]) -> List[str]:
    """Return the imported module names (a from-import of a name: its module)."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    assert isinstance(node, ast.ImportFrom)
    base = _absolute(name, path, node)
    out = []
    for alias in node.names:
        sub = f'{base}.{alias.name}'
        out.append(sub if sub in known else base)
    return out


def graph() -> Tuple[List[Edge], Dict[str, List[str]]]:
    """
    Return the package-internal import edges and {module: third-party top-level names}.

    The third-party names are those imported at module level.
    """
    known = modules()
    edges: List[Edge] = []
    external: Dict[str, List[str]] = {}
    for name, path in known.items():
        external[name] = []
        for node, function in imports_of(name, path):
            statement = ast.get_source_segment(path.read_text(), node) or ''
            statement = ' '.join(statement.split())
            for target in _targets(name, path, node, set(known)):
                if target == PACKAGE or target.startswith(PACKAGE + '.'):
                    if target != name:
                        edges.append(Edge(name, target, node.lineno, statement, function))
                elif function is None:
                    external[name].append(target.split('.')[0])
    return edges, external


def lazy_imports() -> List[Tuple[str, int, str, Optional[str], str]]:
    """Return (module, line, top-level name, function, statement) of function-level imports."""
    known = modules()
    out = []
    for name, path in known.items():
        text = path.read_text() if path.suffix == '.py' else ''
        for node, function in imports_of(name, path):
            if function is None:
                continue
            statement = ' '.join((ast.get_source_segment(text, node) or '').split())
            for target in _targets(name, path, node, set(known)):
                out.append((name, node.lineno, target, function, statement))
    return out


def find_cycle(nodes: Iterable[str], edges: Dict[str, Set[str]]) -> Optional[List[str]]:
    """Return one cycle [a, b, ..., a] of the directed graph, or None."""
    colour: Dict[str, int] = {}
    stack: List[str] = []

    def visit(node: str) -> Optional[List[str]]:
        colour[node] = 1
        stack.append(node)
        for nxt in sorted(edges.get(node, ())):
            if colour.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in colour:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        colour[node] = 2
        return None

    for node in sorted(nodes):
        if node not in colour:
            found = visit(node)
            if found:
                return found
    return None


def find_cycles(nodes: Iterable[str], edges: Dict[str, Set[str]]) -> List[List[str]]:
    """Return one cycle per strongly connected component of more than one node."""
    nodes = sorted(nodes)
    reverse: Dict[str, Set[str]] = {}
    for a, targets in edges.items():
        for b in targets:
            reverse.setdefault(b, set()).add(a)

    def reach(start: str, table: Dict[str, Set[str]]) -> Set[str]:
        seen, todo = {start}, [start]
        while todo:
            for nxt in table.get(todo.pop(), ()):
                if nxt not in seen:
                    seen.add(nxt)
                    todo.append(nxt)
        return seen

    cycles, done = [], set()
    for node in nodes:
        if node in done:
            continue
        component = reach(node, edges) & reach(node, reverse)
        done |= component
        if len(component) > 1:
            inside = {a: edges.get(a, set()) & component for a in component}
            cycles.append(find_cycle(component, inside))
    return cycles


def _format(edges: Sequence[Edge]) -> str:
    return '\n'.join(f'  {e.source} ({layer_of(e.source)}) -> {e.target} '
                     f'({layer_of(e.target)})\n      {e.where()}' for e in edges)


@pytest.fixture(scope='module')
def import_graph() -> Tuple[List[Edge], Dict[str, List[str]]]:
    """Parse the package's import graph once for the module."""
    return graph()


def test_every_module_has_a_layer():
    unmapped = sorted(m for m in modules() if layer_of(m) is None)
    assert not unmapped, ('modules without a layer (add them to LAYERS in '
                          f'test/test_layers.py and to docs/architecture.md): {unmapped}')


def test_layer_map_places_the_tools_above_the_nodes():
    expected = {'lie.base': 'lie', 'control.regulator': 'control', 'config': 'config',
                'argtypes': 'config', 'sim.closed_loop': 'sim', 'bag.writer': 'bag',
                'bag.loopbag': 'bag', 'bag.cli': 'bag', 'nodes.demo': 'nodes',
                'nodes.recorder_node': 'nodes', 'tools.replay': 'tools',
                'tools.open_loop': 'tools', 'tools.bag_plot': 'tools', 'tools.bag_cli': 'tools',
                'cli': 'cli'}
    assert {m: layer_of(f'{PACKAGE}.{m}') for m in expected} == expected
    assert layer_of(PACKAGE) == 'lie'
    assert layer_of(f'{PACKAGE}.climate') is None        # a prefix matches whole names only


def test_the_parser_sees_hidden_edges():
    """The check reads imports inside functions too (a sanity check of the parser)."""
    source = 'import os\n\ndef f():\n    from .b import c\n    import lie_regulator_ros.x\n'
    tree = ast.parse(source)
    visitor = _Visitor()
    visitor.visit(tree)
    assert [(type(n).__name__, f) for n, f in visitor.found] == [
        ('Import', None), ('ImportFrom', 'f'), ('Import', 'f')]
    node = visitor.found[1][0]
    assert _absolute(f'{PACKAGE}.bag.a', ROOT / 'bag' / 'a.py', node) == f'{PACKAGE}.bag.b'
    assert _absolute(f'{PACKAGE}.bag', ROOT / 'bag' / '__init__.py', node) == \
        f'{PACKAGE}.bag.b'


def test_no_upward_import(import_graph):
    edges, _ = import_graph
    upward = [e for e in edges if LAYER_INDEX[layer_of(e.target)] > LAYER_INDEX[
        layer_of(e.source)] and not allowed('upward', e.source, e.target)]
    order = ' -> '.join(name for name, _ in LAYERS)
    assert not upward, (f'{len(upward)} imports run up the layers ({order}):\n'
                        + _format(upward))


def test_no_cycle_between_layers(import_graph):
    edges, _ = import_graph
    layer_edges: Dict[str, Set[str]] = {}
    for e in edges:
        a, b = layer_of(e.source), layer_of(e.target)
        if a != b:
            layer_edges.setdefault(a, set()).add(b)
    cycle = find_cycle(LAYER_INDEX, layer_edges)
    if cycle:
        witnesses = [e for e in edges for a, b in zip(cycle, cycle[1:])
                     if (layer_of(e.source), layer_of(e.target)) == (a, b)]
        pytest.fail(f'layer cycle {" -> ".join(cycle)}:\n{_format(witnesses)}')


def test_no_cycle_between_modules(import_graph):
    edges, _ = import_graph
    table: Dict[str, Set[str]] = {}
    for e in edges:
        if not allowed('cycle', e.source, e.target):
            table.setdefault(e.source, set()).add(e.target)
    report = []
    for cycle in find_cycles(modules(), table):
        hops = [next(e for e in edges if (e.source, e.target) == (a, b))
                for a, b in zip(cycle, cycle[1:])]
        report.append(f'import cycle {" -> ".join(cycle)}:\n{_format(hops)}')
    assert not report, '\n'.join(report)


def test_lower_layers_import_no_ros_at_module_level(import_graph):
    _, external = import_graph
    bad = sorted(f'  {m} ({layer_of(m)}) imports {sorted(set(names) & ROS_PACKAGES)}'
                 for m, names in external.items()
                 if layer_of(m) in ROS_FREE and set(names) & ROS_PACKAGES)
    assert not bad, ('modules of the ROS-free layers import ROS at module level:\n'
                     + '\n'.join(bad))


def _heavy(edges: Sequence[Edge], external: Dict[str, List[str]]) -> Dict[str, Set[str]]:
    """Return {module: the optional dependencies its import loads} ('ROS', 'matplotlib')."""
    def kind(top: str) -> Optional[str]:
        return 'ROS' if top in ROS_PACKAGES else top if top in LAZY_OK else None

    table: Dict[str, Set[str]] = {m: {k for k in map(kind, names) if k}
                                  for m, names in external.items()}
    eager: Dict[str, Set[str]] = {}
    for e in edges:
        if e.in_function is None:
            eager.setdefault(e.source, set()).add(e.target)
    changed = True
    while changed:
        changed = False
        for module, targets in eager.items():
            for target in targets:
                extra = table.get(target, set()) - table[module]
                if extra:
                    table[module] |= extra
                    changed = True
    return table


def test_imports_inside_functions_defer_an_optional_dependency(import_graph):
    """
    An import inside a function must keep an optional, heavy dependency out of its module.

    A third-party import: rclpy, a ROS package or matplotlib. A package module: one that
    loads ROS or matplotlib which the importing module does not load already.
    """
    edges, external = import_graph
    heavy = _heavy(edges, external)
    bad = []
    for module, line, target, function, statement in lazy_imports():
        if allowed('lazy', module, target):
            continue
        if target.startswith(PACKAGE + '.') or target == PACKAGE:
            if heavy.get(target, set()) - heavy[module]:
                continue
        elif target.split('.')[0] in LAZY_OK:
            continue
        path = module_path(module).relative_to(ROOT.parent)
        entry = f'  {path}:{line} in {function}(): {statement}'
        if entry not in bad:
            bad.append(entry)
    assert not bad, (f'{len(bad)} imports inside functions defer nothing optional (move them '
                     'to the top of the module; only rclpy, ROS packages, matplotlib and '
                     'the modules that load them may be deferred):\n' + '\n'.join(bad))


def test_allow_list_is_current(import_graph):
    edges, _ = import_graph
    pairs = {(e.source, e.target) for e in edges}
    lazy = {(m, t) for m, _, t, _, _ in lazy_imports()}
    stale = [f'{a.name}: {edge}' for a in ALLOWED for edge in a.edges
             if edge not in pairs or ('lazy' in a.checks and edge not in lazy)]
    assert not stale, f'ALLOWED entries that match no import any more: {stale}'
