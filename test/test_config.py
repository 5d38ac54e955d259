"""Scenario files: every shipped file loads, bad files fail naming the key."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from lie_regulator_ros.config import check_value, load_scenario, PARAMETERS, ypr_to_matrix

CONFIG = Path(__file__).resolve().parents[1] / 'config'
#: The shipped scenario files (campaign_*.yaml are campaign files: test/sim/test_campaign.py).
SCENARIOS = sorted(p.name for p in CONFIG.glob('*.yaml') if not p.name.startswith('campaign_'))


@pytest.mark.parametrize('name', SCENARIOS)
def test_shipped_scenarios_load(name):
    scenario = load_scenario(CONFIG / name)
    assert scenario.duration > 0 and scenario.control_period > 0


def test_paper_settings():
    s = load_scenario(CONFIG / 'paper_so3_backstepping.yaml')
    np.testing.assert_allclose(s.plant.inertia, np.diag([2.0, 1.5, 1.0]))
    np.testing.assert_allclose(s.exosystem_initial, ypr_to_matrix([180.0, 45.0, 45.0]))
    assert (s.regulator.gains.k_p, s.regulator.gains.k_i, s.regulator.gains.k_d) == (2, 0.4, 2)
    u = load_scenario(CONFIG / 'paper_so3_uncertain_inertia.yaml')
    np.testing.assert_allclose(u.plant.inertia, np.diag([2.2, 1.3, 1.1]))
    np.testing.assert_allclose(u.regulator.inertia, np.diag([2.0, 1.5, 1.0]))


def _write(tmp_path, edit):
    raw = yaml.safe_load((CONFIG / 'paper_so3_backstepping.yaml').read_text())
    # '/**/regulator' and 'regulator' are the same section for the loader.
    data = {key if key == '/**' else key.split('/')[-1]: body for key, body in raw.items()}
    edit(data)
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize('edit, match', [
    (lambda d: d['regulator']['ros__parameters'].update(k_p=-1.0), r'regulator\.k_p: must be > 0'),
    (lambda d: d['regulator']['ros__parameters'].update(k_pp=1.0), r'regulator\.k_pp: unknown'),
    (lambda d: d['regulator']['ros__parameters'].update(mode='fast'),
     r'regulator\.mode: must be one of backstepping, kinematic, general'),
    (lambda d: d['regulator']['ros__parameters'].update(inertia=[1.0, -1.0, 1.0]),
     r'regulator\.inertia: must be positive definite'),
    (lambda d: d['plant']['ros__parameters'].update(integrator_substeps=0),
     r'plant\.integrator_substeps: must be >= 1'),
    (lambda d: d['exosystem']['ros__parameters'].update(harmonic_amplitudes=[1.0, 2.0]),
     r'exosystem\.harmonic_amplitudes: expected 3 values per frequency'),
    (lambda d: d['/**']['ros__parameters'].update(reference_directions=[1.0, 0.0]),
     r'reference_directions: expected a multiple of 3'),
    (lambda d: d['/**']['ros__parameters'].update(group='SO4'), r'group: must be one of'),
    (lambda d: d['/**']['ros__parameters'].update(control_period='fast'),
     r'control_period: expected a number'),
    (lambda d: d.update(regulatr={'ros__parameters': {}}), r"unknown section 'regulatr'"),
    (lambda d: d['simulation']['ros__parameters'].update(duration=float('nan')),
     r'simulation\.duration: must be > 0'),
    (lambda d: d['regulator']['ros__parameters'].update(direction_weights=[1.0, 0.0]),
     r'regulator\.direction_weights\[1\]: must be > 0'),
])
def test_bad_scenarios_name_the_key(tmp_path, edit, match):
    with pytest.raises(ValueError, match=match):
        load_scenario(_write(tmp_path, edit))


def test_missing_and_invalid_files(tmp_path):
    with pytest.raises(ValueError, match='not found'):
        load_scenario(tmp_path / 'nope.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('regulator: [1, 2')
    with pytest.raises(ValueError, match='not valid YAML'):
        load_scenario(bad)


def test_every_parameter_has_a_description_and_valid_default():
    for section, items in PARAMETERS.items():
        for item in items:
            assert item.description, (section, item.name)
            assert item.kind in ('double', 'double_array', 'integer', 'bool', 'string',
                                 'names')
            assert check_value(section, item, item.default) == item.default, item.name


def test_namespaced_section_keys_are_equivalent(tmp_path):
    raw = yaml.safe_load((CONFIG / 'paper_so3_backstepping.yaml').read_text())
    assert '/**/regulator' in raw
    bare = {key if key == '/**' else key.split('/')[-1]: body for key, body in raw.items()}
    path = tmp_path / 'bare.yaml'
    path.write_text(yaml.safe_dump(bare))
    reference = load_scenario(CONFIG / 'paper_so3_backstepping.yaml')
    assert load_scenario(path).values == reference.values
