"""The Foxglove layout in foxglove/ shows what the graph publishes (no viewer needed to check it)."""

from __future__ import annotations

import json
import re
from pathlib import Path

LAYOUT = Path(__file__).resolve().parents[1] / 'foxglove' / 'bioplan_layout.json'


def _leaves(node):
    if isinstance(node, str):
        return [node]
    return _leaves(node['first']) + _leaves(node['second'])


def _topic_types():
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState
    from visualization_msgs.msg import MarkerArray

    from bioplan_msgs.msg import SafetyStatus
    from bioplan_safety import names
    return {names.SAFETY_STATUS_TOPIC: SafetyStatus, names.SCENE_MARKERS_TOPIC: MarkerArray,
            names.SCENE_WRENCH_TOPIC: WrenchStamped, names.SCENE_LIMB_JOINTS_TOPIC: JointState,
            names.SCENE_ROBOT_JOINTS_TOPIC: JointState}


def _has_field(msg_type, fields) -> bool:
    for name in fields:
        types = msg_type.get_fields_and_field_types()
        if name not in types:
            return False
        value = getattr(msg_type(), name)
        msg_type = type(value)
        if not hasattr(msg_type, 'get_fields_and_field_types'):
            return name == fields[-1]
    return True


def test_layout_panels_and_paths_exist():
    layout = json.loads(LAYOUT.read_text())
    panels = layout['configById']
    leaves = _leaves(layout['layout'])
    assert sorted(leaves) == sorted(panels), 'every panel placed once'
    assert {p.split('!')[0] for p in panels} >= {'3D', 'Plot', 'StateTransitions'}
    topics = _topic_types()
    three_d = next(c for p, c in panels.items() if p.startswith('3D!'))
    assert three_d['topics']['/bioplan/scene/markers']['visible'] is True
    assert three_d['followTf'] == 'world'
    (script,) = layout['userNodes'].values()
    source = script['sourceCode']
    output = re.search(r'export const output = "([^"]+)"', source).group(1)
    assert output.startswith('/studio_script/')
    inputs = json.loads(re.search(r'export const inputs = (\[[^\]]*\])', source).group(1))
    assert set(inputs) <= set(topics)
    script_fields = set(re.findall(r'^\s+(\w+): number;', source, re.MULTILINE))
    # the script reads only fields that SafetyStatus has
    for path in re.findall(r's\.((?:\w+\.)*\w+)', source):
        assert _has_field(topics[inputs[0]], path.split('.')), path
    plotted = [p['value'] for c in panels.values() for p in c.get('paths', [])]
    assert plotted
    for value in plotted:
        topic, _, path = value.partition('.')
        if topic == output:
            assert path in script_fields, value
        else:
            assert topic in topics and _has_field(topics[topic], path.split('.')), value
    # the forces are shown against their limits
    for limit in ('shoulder_force_max', 'elbow_force_max', 'elbow_torque_max'):
        assert f'{output}.{limit}' in plotted
    assert '/bioplan/safety_status.state' in plotted
