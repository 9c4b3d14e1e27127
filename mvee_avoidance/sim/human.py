"""
Moved to :mod:`mvee_avoidance.sim.people` (body, script, person, scenarios).

this alias keeps the old import path for this release.
"""
from mvee_avoidance.sim.people import (ARMS, BodyDimensions, Capsules, MAX_POINT_SPEED,
                                       MAX_WALK_SPEED, MotionScript, PART_NAMES, PERSON_COLORS,
                                       PaperParameters, Person, RandomParameters, Reach,
                                       ReachParameters, ScriptBuilder, WalkParameters,
                                       inverse_min_jerk, min_jerk, paper_person, parse_paper,
                                       parse_random, parse_reach, parse_walk, people_from_config,
                                       random_people, reach_person, stand_point_for_reach,
                                       validate_scenario_parameters, vector_norm, walk_person,
                                       with_time_shift, wrap_angle)

__all__ = ['ARMS', 'BodyDimensions', 'Capsules', 'MAX_POINT_SPEED', 'MAX_WALK_SPEED',
           'MotionScript', 'PART_NAMES', 'PERSON_COLORS', 'PaperParameters', 'Person',
           'RandomParameters', 'Reach', 'ReachParameters', 'ScriptBuilder', 'WalkParameters',
           'inverse_min_jerk', 'min_jerk', 'paper_person', 'parse_paper', 'parse_random',
           'parse_reach', 'parse_walk', 'people_from_config', 'random_people', 'reach_person',
           'stand_point_for_reach', 'validate_scenario_parameters', 'vector_norm', 'walk_person',
           'with_time_shift', 'wrap_angle']
