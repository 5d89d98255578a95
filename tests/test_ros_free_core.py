"""Only the modules named in ROS_MODULES may use ROS; every other module is ROS-free core.

``ROS_MODULES`` below is the one list of the modules that may import rclpy, a message package or
another module of this list: the nodes, the ROS glue and the tools and benches that join the
graph. Every other module under ``src/<package>/<package>/`` is core, and two checks hold it to that:

- it imports in a fresh Python where rclpy and every ROS python package are blocked, so a core
  module that imports one, itself or through any module it imports, fails and is named;
- its source has no import of rclpy, a message package or a ROS_MODULES module anywhere, not even
  inside a function (a ROS dependency that waits for its first call is still a ROS dependency).

A module that starts importing rclpy is therefore caught, never silently reclassified: to make it
a ROS module, add it to ROS_MODULES here (and say why in its group). An entry for a module that no
longer exists, or no longer uses ROS, fails too, so the list stays exact.
"""

from __future__ import annotations

import ast
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / 'src'
PACKAGES = ('bioplan_safety', 'bioplan_planner', 'bioplan_executor')

# The allowlist: per package, the modules that may use ROS, grouped by why.
ROS_MODULES: dict[str, dict[str, str]] = {
    'bioplan_safety': {
        # ROS glue; the graph's names (bioplan_safety.names) and bioplan_safety.params stay ROS-free.
        'bioplan_safety.ros.qos': 'ROS glue',
        'bioplan_safety.ros.convert': 'ROS glue',
        'bioplan_safety.ros.services': 'ROS glue',
        'bioplan_safety.ros.lifecycle': 'ROS glue',
        'bioplan_safety.ros.raw': 'ROS glue',
        'bioplan_safety.ros.params': 'declares node parameters',
        'bioplan_safety.ros.rclpy_private': "rclpy's private API",
        'bioplan_safety.monitor.node': 'node',
        'bioplan_safety.monitor.scene_msgs': 'scene -> visualization_msgs conversion',
        'bioplan_safety.bags.recorder_node': 'node',
        'bioplan_safety.bags.replay': 'publishes a bag into the graph',
        'bioplan_safety.bench.monitor': 'bench that starts nodes',
    },
    'bioplan_planner': {
        'bioplan_planner.planner_node': 'node',
    },
    'bioplan_executor': {
        'bioplan_executor.execution.node': 'node',
        'bioplan_executor.execution.node_io': "the executor node's on-demand reads",
        'bioplan_executor.execution.node_params': "the executor node's parameters",
        'bioplan_executor.execution.node_recovery': "the executor node's Recover action",
        'bioplan_executor.driver.node': 'node',
        'bioplan_executor.operator.client': 'ROS client of the operator tools',
        'bioplan_executor.operator.cli': 'operator tool (OperatorClient)',
        'bioplan_executor.operator.app': 'operator tool (node in the web server)',
        'bioplan_executor.operator.page': 'operator tool (the station page, reads the node)',
        'bioplan_executor.launcher': 'starts the graph, probes it with a node',
        'bioplan_executor.main_job': 'starts the graph (launcher, OperatorClient)',
        'bioplan_executor.bench.driver': 'bench that starts nodes',
        'bioplan_executor.bench.robot': 'bench that starts nodes (--driver: bench.driver)',
        'bioplan_executor.bench.gui': 'bench that starts the graph (launcher)',
    },
}

# Top-level python packages of a ROS installation: blocked while the core modules import.
ROS_PYTHON = re.compile(r'(rclpy|rpyutils|rcl_\w+|rmw\w*|rosidl\w*|ament_\w+|launch\w*|ros2\w*|tf2\w*'
                        r'|builtin_interfaces|\w+_msgs|\w+_srvs|\w+_interfaces)')
# ROS build tooling that core modules may import inside a function (share-directory lookup,
# message type descriptions): pure Python, no rclpy, no graph. The import check still blocks it.
LAZY_TOOLING = re.compile(r'(ament_index_python|rosidl_parser)')

# Run in a fresh interpreter: a meta-path finder refuses every ROS package before anything is
# imported, then every core module is imported from the given roots; prints one JSON object
# {module: why it failed}.
_IMPORT_SCRIPT = r'''
import importlib, importlib.abc, json, re, sys, traceback
roots, modules, pattern = json.loads(sys.argv[1])
ros = re.compile(pattern)

class BlockRos(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if ros.fullmatch(name.partition('.')[0]):
            raise ModuleNotFoundError(f'{name} is blocked (a ROS package)', name=name)
        return None

preloaded = sorted(m for m in sys.modules if ros.fullmatch(m.partition('.')[0]))
assert not preloaded, f'ROS packages imported before the check: {preloaded}'
sys.meta_path.insert(0, BlockRos())
sys.path[:0] = roots
failures = {}
for name in modules:
    try:
        module = importlib.import_module(name)
    except BaseException as error:
        chain = [f'{f.filename[len(r) + 1:]}:{f.lineno}' for f in traceback.extract_tb(error.__traceback__)
                 for r in roots if f.filename.startswith(r + '/')]
        failures[name] = f'{type(error).__name__}: {error}; via ' + ' -> '.join(chain)
        continue
    if not any(str(module.__file__).startswith(r) for r in roots):
        failures[name] = f'imported from {module.__file__}, outside {roots}'
print(json.dumps(failures))
'''


def _modules(root: Path, package: str) -> dict[str, Path]:
    """Every module of src/<package>/<package>/ under root, dotted name -> file."""
    modules = {}
    for path in sorted((root / package / package).rglob('*.py')):
        parts = list(path.relative_to(root / package).with_suffix('').parts)
        if parts[-1] == '__init__':
            parts.pop()
        modules['.'.join(parts)] = path
    return modules


def _allowed(package: str) -> set[str]:
    return set(ROS_MODULES[package])


def _all_allowed() -> set[str]:
    return set().union(*(ROS_MODULES[p] for p in ROS_MODULES))


def import_failures(root: Path, package: str) -> dict[str, str]:
    """Core modules of ``package`` that do not import with ROS blocked: module -> reason."""
    core = [m for m in _modules(root, package) if m not in _allowed(package)]
    roots = [str(root / p) for p in PACKAGES if (root / p).is_dir()]
    result = subprocess.run([sys.executable, '-c', _IMPORT_SCRIPT,
                             json.dumps([roots, core, ROS_PYTHON.pattern])],
                            capture_output=True, text=True, timeout=240, cwd=root)
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads(result.stdout.strip().splitlines()[-1])


def _imported_names(module: str, path: Path) -> list[tuple[int, str]]:
    """(line, dotted name) of every import in the file, at any depth; relative ones resolved."""
    package = module if path.name == '__init__.py' else module.rpartition('.')[0]
    names = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ''
            if node.level:
                anchor = package.split('.')[:len(package.split('.')) - node.level + 1]
                base = '.'.join(anchor + ([base] if base else []))
            names.append((node.lineno, base))
            names += [(node.lineno, f'{base}.{alias.name}') for alias in node.names]
    return names


def ros_imports(module: str, path: Path) -> list[str]:
    """The ROS imports of one module's source: 'line: name' for rclpy, messages, ROS_MODULES."""
    allowed = _all_allowed()
    found = []
    for line, name in _imported_names(module, path):
        top = name.partition('.')[0]
        if (ROS_PYTHON.fullmatch(top) and not LAZY_TOOLING.fullmatch(top)) or name in allowed:
            found.append(f'{path.name}:{line}: {name}')
    return found


def source_violations(root: Path, package: str) -> dict[str, list[str]]:
    """Core modules of ``package`` whose source imports ROS somewhere: module -> imports."""
    violations = {}
    for module, path in _modules(root, package).items():
        if module not in _allowed(package):
            found = ros_imports(module, path)
            if found:
                violations[module] = found
    return violations


# --- the checks on the tree -------------------------------------------------------------------

def check_import(root: Path, package: str) -> None:
    failures = import_failures(root, package)
    if failures:
        raise AssertionError(f'{package}: core modules that need ROS to import (make them ROS-free or '
                             'add them to ROS_MODULES):\n' + '\n'.join(f'{m}: {w}' for m, w in failures.items()))


def check_source(root: Path, package: str) -> None:
    violations = source_violations(root, package)
    if violations:
        raise AssertionError(f'{package}: core modules with ROS imports (make them ROS-free or add '
                             'them to ROS_MODULES):\n' + '\n'.join(f'{m}: {v}' for m, v in violations.items()))


@pytest.mark.parametrize('package', PACKAGES)
def test_core_modules_import_without_ros(package):
    core = [m for m in _modules(SRC, package) if m not in _allowed(package)]
    assert len(core) >= 5, f'{package}: only {core} are core'
    check_import(SRC, package)


@pytest.mark.parametrize('package', PACKAGES)
def test_core_modules_import_no_ros_even_lazily(package):
    check_source(SRC, package)


def allowlist_problems(allowlist: dict[str, dict[str, str]]) -> list[str]:
    """Entries of the allowlist that name no module, or a module that imports no ROS."""
    problems = []
    for package, entries in allowlist.items():
        modules = _modules(SRC, package)
        for module in sorted(entries):
            if module not in modules:
                problems.append(f'{module}: no such module (stale entry)')
            elif not ros_imports(module, modules[module]):
                problems.append(f'{module}: imports no ROS (drop the entry)')
    return problems


def test_allowlist_names_existing_modules_that_use_ros():
    assert set(ROS_MODULES) == set(PACKAGES)
    assert allowlist_problems(ROS_MODULES) == []


# --- the checks catch what they claim to catch (on a copy of the tree) ------------------------

@pytest.fixture(scope='module')
def tree_copy(tmp_path_factory):
    """Copies src/<package>/<package>/ of every package; returns a function that makes a fresh one."""
    base = tmp_path_factory.mktemp('src_copies')
    count = [0]

    def fresh() -> Path:
        count[0] += 1
        root = base / f'src{count[0]}'
        for package in PACKAGES:
            shutil.copytree(SRC / package / package, root / package / package,
                            ignore=shutil.ignore_patterns('__pycache__'))
        return root
    return fresh


def _prepend(path: Path, text: str) -> None:
    """Insert text as the module's first statement (after its docstring and __future__ imports)."""
    source = path.read_text()
    lines = source.splitlines(keepends=True)
    tree = ast.parse(source)
    after = 0
    for node in tree.body:
        if (isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)) or \
                (isinstance(node, ast.ImportFrom) and node.module == '__future__'):
            after = node.end_lineno
        else:
            break
    path.write_text(''.join(lines[:after]) + text + ''.join(lines[after:]))


def test_the_unmodified_copy_passes(tree_copy):
    root = tree_copy()
    for package in PACKAGES:
        check_import(root, package)
        check_source(root, package)


@pytest.mark.parametrize('injected, blocked', [
    ('import rclpy\n', 'rclpy'),
    ('from geometry_msgs.msg import Point\n', 'geometry_msgs'),
    ('from bioplan_safety.ros import lifecycle\n', 'rclpy'),    # through the ROS glue
], ids=['rclpy', 'message-package', 'ros-glue'])
def test_a_core_module_that_imports_ros_fails_and_is_named(tree_copy, injected, blocked):
    root = tree_copy()
    _prepend(root / 'bioplan_safety' / 'bioplan_safety' / 'biomech' / 'forces.py', injected)
    failures = import_failures(root, 'bioplan_safety')
    assert 'bioplan_safety.biomech.forces' in failures, failures
    assert f'{blocked} is blocked' in failures['bioplan_safety.biomech.forces']
    assert 'bioplan_safety/biomech/forces.py:' in failures['bioplan_safety.biomech.forces']
    with pytest.raises(AssertionError, match=r'(?m)^bioplan_safety\.biomech\.forces: ModuleNotFoundError'):
        check_import(root, 'bioplan_safety')
    # Transitively: the modules that import forces fail too, in other packages as well.
    assert 'bioplan_safety.monitor.core' in failures
    assert 'bioplan_planner.limb_planner' in import_failures(root, 'bioplan_planner')
    violations = source_violations(root, 'bioplan_safety')
    assert list(violations) == ['bioplan_safety.biomech.forces'], violations
    with pytest.raises(AssertionError, match=r"(?m)^bioplan_safety\.biomech\.forces: \['forces\.py:\d+: "):
        check_source(root, 'bioplan_safety')


def test_a_lazy_rclpy_import_in_a_core_module_fails_and_is_named(tree_copy):
    root = tree_copy()
    path = root / 'bioplan_planner' / 'bioplan_planner' / 'scenarios.py'
    path.write_text(path.read_text() + '\n\ndef _spin():\n    import rclpy\n    return rclpy\n')
    assert import_failures(root, 'bioplan_planner') == {}       # importing it does not run it
    violations = source_violations(root, 'bioplan_planner')
    assert list(violations) == ['bioplan_planner.scenarios'], violations
    assert violations['bioplan_planner.scenarios'][0].endswith(': rclpy')
    with pytest.raises(AssertionError, match=r'(?m)^bioplan_planner\.scenarios: '):
        check_source(root, 'bioplan_planner')


def test_a_stale_or_ros_free_allowlist_entry_is_reported():
    allowlist = {**ROS_MODULES,
                 'bioplan_safety': {**ROS_MODULES['bioplan_safety'], 'bioplan_safety.ros.gone': 'node'},
                 'bioplan_planner': {**ROS_MODULES['bioplan_planner'], 'bioplan_planner.scenarios': 'node'}}
    assert allowlist_problems(allowlist) == ['bioplan_safety.ros.gone: no such module (stale entry)',
                                             'bioplan_planner.scenarios: imports no ROS (drop the entry)']
