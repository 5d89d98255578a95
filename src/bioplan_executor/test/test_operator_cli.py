"""The operator command line's recovery commands parse as documented (no graph needed)."""

import pytest

from bioplan_executor.operator.cli import build_parser


def test_recovery_commands_parse():
    p = build_parser()
    a = p.parse_args(['--json', 'recover', '--to', 'rest'])
    assert a.json and a.command == 'recover' and a.to == 'rest' and a.joints == []
    a = p.parse_args(['recover', '--joints', '0,1.57,0,0.2,0'])
    assert a.joints == [0.0, 1.57, 0.0, 0.2, 0.0] and a.to == ''
    a = p.parse_args(['retreat'])
    assert a.command == 'retreat' and a.plan_id == '' and a.speed == 1.0 and not a.no_record
    a = p.parse_args(['resume', 'limb-0001', '--speed', '0.5', '--no-record'])
    assert a.plan_id == 'limb-0001' and a.speed == 0.5 and a.no_record
    assert p.parse_args(['release']).command == 'release'


@pytest.mark.parametrize('argv', [['recover'], ['recover', '--to', 'rest', '--joints', '0,0,0,0,0'],
                                  ['recover', '--joints', 'a,b'], ['release', 'plan']])
def test_bad_recovery_commands_are_refused(argv):
    with pytest.raises(SystemExit):
        build_parser().parse_args(argv)
