"""
The simulated people.

``body`` (dimensions, capsules, speed limits, minimum jerk), ``script`` (motion timelines and their
builder), ``person`` (a body following a script, posed as a pure function of time) and
``scenarios`` (the sim config's paper, reach, walk and random people). Every public name of these
modules is importable from here.
"""

from mvee_avoidance.sim.people.body import (PART_NAMES, ARMS, MAX_WALK_SPEED, MAX_POINT_SPEED,
                                            PERSON_COLORS, BodyDimensions, vector_norm, Capsules,
                                            min_jerk, inverse_min_jerk, wrap_angle)
from mvee_avoidance.sim.people.script import (Reach, MotionScript, ScriptBuilder)
from mvee_avoidance.sim.people.person import (Person)
from mvee_avoidance.sim.people.scenarios import (stand_point_for_reach, PaperParameters,
                                                 ReachParameters, WalkParameters, RandomParameters,
                                                 parse_paper, parse_reach, parse_walk,
                                                 parse_random, paper_person, reach_person,
                                                 walk_person, random_people,
                                                 validate_scenario_parameters, people_from_config,
                                                 with_time_shift)

__all__ = ['ARMS', 'BodyDimensions', 'Capsules', 'MAX_POINT_SPEED', 'MAX_WALK_SPEED',
           'MotionScript', 'PART_NAMES', 'PERSON_COLORS', 'PaperParameters', 'Person',
           'RandomParameters', 'Reach', 'ReachParameters', 'ScriptBuilder', 'WalkParameters',
           'inverse_min_jerk', 'min_jerk', 'paper_person', 'parse_paper', 'parse_random',
           'parse_reach', 'parse_walk', 'people_from_config', 'random_people', 'reach_person',
           'stand_point_for_reach', 'validate_scenario_parameters', 'vector_norm', 'walk_person',
           'with_time_shift', 'wrap_angle']
