"""
The adversarial campaign: seeded scenes, the closed loop, and the first ten seeds in the suite.

The full campaign (`mvee_campaign --episodes 300`) is a script; here the first ten seeds run
with the package's controller and without avoidance, so that a change that lets a person touch
the arm, or makes the scenes harmless, fails the suite.
"""
import math

import numpy as np
import pytest

from mvee_avoidance.campaign.runner import (METHODS, _sim_config, build_scene, episode,
                                            run_campaign, summarise, table)
from mvee_avoidance.campaign.scenes import KINDS

SEEDS = range(10)


@pytest.fixture(scope='module')
def config():
    return _sim_config(noise=True)


@pytest.fixture(scope='module')
def scenes(config):
    return [build_scene(seed, None, config) for seed in SEEDS]


def test_scenes_are_a_function_of_their_seed(config, scenes):
    again = build_scene(3, None, config)
    first = scenes[3]
    assert again.description == first.description and again.kind == first.kind
    np.testing.assert_array_equal(again.goal, first.goal)
    for t in (0.0, 1.0, 2.5):
        for a, b in zip(again.people, first.people):
            np.testing.assert_array_equal(a.capsules_at(t).a, b.capsules_at(t).a)
    assert {s.kind for s in scenes} <= set(KINDS) and len({s.kind for s in scenes}) >= 3


def test_nobody_stands_in_the_pedestal_or_touches_the_arm_before_their_threat(scenes):
    for scene in scenes:
        for person in scene.people:
            for t in np.arange(0.0, scene.duration, 0.25):
                pelvis = person.pelvis_at(t)
                assert math.hypot(*pelvis) >= 0.35, (scene.seed, t)


@pytest.mark.integration
def test_the_first_ten_seeds_touch_the_arm_without_avoidance_and_not_with_it():
    # through the runner mvee_campaign uses, one worker per core (noise on, as the campaign)
    results = run_campaign(len(SEEDS), SEEDS.start, methods=('none', 'mvee'))
    assert len(results) == 2 * len(SEEDS) and not [e for e in results if 'error' in e]
    summary = summarise(results)
    print(table(summary))
    none, mvee = summary['none'], summary['mvee']
    assert none['contacts'] >= 6, 'the scenes must be threats'
    assert mvee['contacts'] == 0, [(e['seed'], e['contacts']) for e in results
                                   if e['method'] == 'mvee' and e['contact']]
    stops = [s for e in results if e['method'] == 'mvee'
             for s in e['stops'][:len(e['stops']) - e['stop_at_end']]]
    assert not stops or min(stops) >= 0.5 - 1e-9  # no stop shorter than its dwell
    if mvee['perception_error'].get('frames'):
        assert mvee['perception_error']['max'] <= 0.05


@pytest.mark.integration
def test_a_segment_that_is_no_threat_yet_does_not_hold_back_a_threatened_ones_retreat(config):
    """
    Mechanism (docs/method_choices.md, "Guarded evasion").

    in a protective stop every segment in the 15 cm band was guarded, so a segment 6-11 cm from an
    assumed capsule (174: a person at the pedestal) or within the band of a second person (264)
    vetoed the retreat of the link a hand was coming at, and link 2 (174, 6 mm) and links 4 and 7
    (264, 15 and 10 mm) were touched by a hand slower than they can retreat. Only the segments
    inside the stop's release distance are guarded now; the others may give up clearance down to
    it. Seed 174 here (264 fails before and passes now too; the full campaign is a script).
    """
    result = episode(build_scene(174, None, config), 'mvee', config)
    assert not result['contact'], result['contacts']


def test_methods_are_the_documented_three_and_the_oracles():
    assert set(METHODS) == {'mvee', 'apf', 'none', 'oracle', 'oracle_camera'}
    assert METHODS['none'] == {'method': 'attraction_only', 'ssm_enabled': False}
