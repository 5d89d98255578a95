"""The layering rules of the source tree, checked on the source itself.

- rclpy's private API is used in exactly one module (bioplan_safety.ros.rclpy_private);
- the graph's names (topics, services, actions) are spelled only in bioplan_safety.names;
- no Python file under src/ is longer than MAX_LINES, except the KNOWN_LONG ones being split;
- a package imports (also lazily, inside a function) only bioplan packages its package.xml
  declares, and the declared graph has no cycle;
- every public exception class is named ``...Error``.
"""

from __future__ import annotations

import ast
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / 'src'
MAX_LINES = 750   # about 700 (issue 10): a file this long holds several jobs
# Files still over the limit, each with the open issue that splits it; the list may only shrink.
KNOWN_LONG: dict = {}

PRIVATE_HOME = SRC / 'bioplan_safety' / 'bioplan_safety' / 'ros' / 'rclpy_private.py'
NAMES_HOME = SRC / 'bioplan_safety' / 'bioplan_safety' / 'names.py'

# What counts as rclpy's private API: its C extension, the wait set, taking raw messages by hand,
# and the private methods of ActionClient that LockedActionClient overrides.
PRIVATE_API = re.compile(r'rclpy\.impl|implementation_singleton|(?<![\w.])_rclpy\b|\.take_message\(|'
                         r'(?<!\w)WaitSet\(|_cancel_goal_async|_get_result_async')
# A graph name: a string literal that starts with one of the graph's namespaces (glob patterns
# such as '/bioplan/*' are recorder settings, not names).
GRAPH_NAME = re.compile(r"""['"]/(bioplan|panda|panda_arm_controller|planner|executor|"""
                        r"""safety_monitor|recorder)/[A-Za-z_/]*['"]""")


def _product_modules() -> list[Path]:
    return sorted(p for p in SRC.glob('*/*/**/*.py') if '/test/' not in str(p))


def _code(path: Path) -> str:
    """The source without comments and docstrings (a rule talks about code, not prose)."""
    import ast
    import io
    import tokenize
    source = path.read_text()
    docstrings = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = getattr(node, 'body', [])
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
                    and isinstance(body[0].value.value, str):
                docstrings.add(body[0].lineno)
    out, previous = [], None
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT or (tok.type == tokenize.STRING
                                            and tok.start[0] in docstrings):
            continue
        if tok.type in (tokenize.NAME, tokenize.NUMBER, tokenize.STRING) and previous in (
                tokenize.NAME, tokenize.NUMBER, tokenize.STRING):
            out.append(' ')
        out.append(tok.string)
        previous = tok.type
    return ''.join(out)


def test_the_product_tree_is_found():
    modules = _product_modules()
    assert len(modules) > 50 and PRIVATE_HOME in modules and NAMES_HOME in modules


def test_rclpy_private_api_is_used_in_exactly_one_module():
    users = [p.relative_to(SRC) for p in _product_modules() if PRIVATE_API.search(_code(p))]
    assert users == [PRIVATE_HOME.relative_to(SRC)]


def test_the_private_api_check_sees_a_new_user(tmp_path):
    leaky = tmp_path / 'leaky.py'
    leaky.write_text('"""take_message( in a docstring is prose."""\n'
                     'def f(sub):\n    # WaitSet( in a comment too\n'
                     '    return sub.handle.take_message(sub.msg_type, True)\n')
    assert PRIVATE_API.search(_code(leaky))
    prose = tmp_path / 'prose.py'
    prose.write_text('"""take_message( only in a docstring."""\n')
    assert not PRIVATE_API.search(_code(prose))


def test_graph_names_are_spelled_only_in_names():
    spelled = {str(p.relative_to(SRC)): GRAPH_NAME.findall(_code(p)) for p in _product_modules()
               if p != NAMES_HOME}
    assert {k: v for k, v in spelled.items() if v} == {}
    assert len(GRAPH_NAME.findall(_code(NAMES_HOME))) >= 20


@pytest.mark.parametrize('path', _product_modules(), ids=lambda p: str(p.relative_to(SRC)))
def test_no_module_is_longer_than_the_limit(path):
    lines = len(path.read_text().splitlines())
    name = str(path.relative_to(SRC))
    if name in KNOWN_LONG:
        assert lines > MAX_LINES, f'{name} is short now: remove it from KNOWN_LONG'
    else:
        assert lines <= MAX_LINES, f'{name}: {lines} lines (split it by job)'


def _declared_bioplan_depends(package: str) -> set:
    root = ET.parse(SRC / package / 'package.xml').getroot()
    return {e.text.strip() for e in root if e.tag.endswith('depend') and e.text
            and e.text.strip().startswith('bioplan_')}


def _imported_bioplan_packages(path: Path) -> set:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name.partition('.')[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module.partition('.')[0])
    return {name for name in found if name.startswith('bioplan_')}


PACKAGES = sorted(p.name for p in SRC.iterdir() if (p / 'package.xml').exists())


@pytest.mark.parametrize('package', [p for p in PACKAGES if (SRC / p / p).is_dir()])
def test_a_package_imports_only_the_bioplan_packages_it_declares(package):
    declared = _declared_bioplan_depends(package) | {package}
    undeclared = {str(path.relative_to(SRC)): sorted(_imported_bioplan_packages(path) - declared)
                  for path in sorted((SRC / package).glob('**/*.py'))}
    assert {k: v for k, v in undeclared.items() if v} == {}


def test_the_declared_package_graph_has_no_cycle():
    graph = {p: _declared_bioplan_depends(p) & set(PACKAGES) for p in PACKAGES}
    done: set = set()

    def visit(p, path):
        assert p not in path, f'cycle: {" -> ".join(path + (p,))}'
        if p not in done:
            for q in graph[p]:
                visit(q, path + (p,))
            done.add(p)

    for p in PACKAGES:
        visit(p, ())
    assert graph['bioplan_executor'] >= {'bioplan_planner', 'bioplan_safety'}


def test_the_import_check_sees_a_lazy_import(tmp_path):
    lazy = tmp_path / 'lazy.py'
    lazy.write_text('def f():\n    from bioplan_executor.robot import planner\n    return planner\n')
    assert _imported_bioplan_packages(lazy) == {'bioplan_executor'}


def _exception_classes(path: Path) -> list:
    """Names of the classes a module defines on an exception base (by the base's name)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ClassDef):
            bases = [b.id if isinstance(b, ast.Name) else getattr(b, 'attr', '') for b in node.bases]
            if any(b.endswith(('Error', 'Exception')) for b in bases):
                out.append(node.name)
    return out


def test_every_product_exception_is_named_error():
    # A private class (leading underscore) is control flow inside one module, not an error.
    misnamed = {str(p.relative_to(SRC)): [c for c in _exception_classes(p)
                                          if not c.endswith('Error') and not c.startswith('_')]
                for p in _product_modules()}
    assert {k: v for k, v in misnamed.items() if v} == {}
    assert sum(len(_exception_classes(p)) for p in _product_modules()) >= 30


def _shadowed_module_uses(path: Path, module: str = 'names') -> list:
    """Functions that read ``module.X`` while a local of the same name (an argument or an
    assignment) shadows the module there: ``module.X`` then reads the local, at run time."""
    found = []
    for fn in ast.walk(ast.parse(path.read_text())):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        local = any(a.arg == module for a in fn.args.args + fn.args.kwonlyargs) or any(
            isinstance(n, ast.Name) and n.id == module and isinstance(n.ctx, ast.Store)
            for n in ast.walk(fn))
        if local and any(isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name)
                         and n.value.id == module and n.attr.isupper() for n in ast.walk(fn)):
            found.append(f'{fn.name} (line {fn.lineno})')
    return found


def test_no_function_shadows_the_graph_names_it_reads(tmp_path):
    tests = sorted((SRC.parent / 'tests').glob('**/*.py')) + sorted(SRC.glob('*/test/*.py'))
    shadowed = {str(p): _shadowed_module_uses(p) for p in _product_modules() + tests}
    assert {k: v for k, v in shadowed.items() if v} == {}
    bad = tmp_path / 'bad.py'
    bad.write_text('from bioplan_safety import names\n'
                   'def f(msg):\n    names = msg.joint_names\n    return names.TRAJECTORY_TOPIC\n')
    assert _shadowed_module_uses(bad) == ['f (line 2)']
