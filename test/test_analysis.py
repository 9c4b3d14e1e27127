"""Episode record, Figure 12 plots and the re-rendered animation (mvee_avoidance.analysis)."""
import json

import cv2
import imageio.v3 as iio
import numpy as np
import pytest

from mvee_avoidance import default_urdf_path
from mvee_avoidance.analysis.animation import (CAPTION_HEIGHT, View, frame_times, render_episode,
                                               render_record)
from mvee_avoidance.analysis.episode import EpisodeRecord
from mvee_avoidance.analysis.figures import PANELS, figure12
from mvee_avoidance.testing import default_arm_model

GOAL = np.array([0.0, -0.65, 0.45])


@pytest.fixture(scope='module')
def model():
    return default_arm_model()


def random_record(rng, model, n_joint=700, n_ctrl=300, n_truth=120):
    """Return a record with random contents in every stream (more rows than its first capacity)."""
    record = EpisodeRecord(GOAL, model=model, protective_distance=0.03,
                           metadata={'scenario': 'test'})
    S = record.n_segments
    for t in np.sort(rng.uniform(0, 20, n_joint)):
        record.append_joint(t, model.random_configuration(rng))
    for k, t in enumerate(np.sort(rng.uniform(0, 20, n_ctrl))):
        clearance = rng.uniform(-0.02, 1.5, S)
        clearance[rng.random(S) < 0.2] = np.inf
        weights = rng.random((S, 3))
        weights /= weights.sum(axis=0)
        record.append_control(t, clearance, rng.normal(size=(S, 3)), rng.normal(size=(S, 3)) * 10,
                              weights, rng.normal(size=3), bool(k % 37 < 5), float(rng.random()))
    for t in np.sort(rng.uniform(0, 20, n_truth)):
        clearance = rng.uniform(0.0, 2.0, S)
        clearance[rng.random(S) < 0.1] = np.inf
        record.append_truth(t, clearance)
    record.mark_event('person_closest', 12.5)
    record.mark_event('goal_reached', 18.0)
    return record


STREAM_ARRAYS = ('t_joint', 'q', 'tool_point', 'goal_distance', 't_ctrl', 'clearance',
                 'control_points', 'forces',
                 'weights', 'reaction_force', 'protective_stop', 'speed_scale', 't_truth',
                 'true_clearance')


def test_append_save_load_round_trip(tmp_path, model):
    rng = np.random.default_rng(1)
    record = random_record(rng, model)
    path = record.save(tmp_path / 'episode')
    assert path.name == 'episode.npz' and path.is_file()
    loaded = EpisodeRecord.load(path)
    for name in STREAM_ARRAYS:
        original, restored = getattr(record, name), getattr(loaded, name)
        assert original.shape == restored.shape, name
        assert original.dtype == restored.dtype, name
        assert np.array_equal(original, restored), name
    assert len(record.t_joint) == 700 and len(record.t_ctrl) == 300 and len(record.t_truth) == 120
    assert np.array_equal(loaded.goal, record.goal)
    assert loaded.events == record.events
    assert loaded.metadata == {'scenario': 'test'}
    assert loaded.protective_distance == 0.03 and loaded.n_segments == record.n_segments
    assert loaded.summary() == record.summary()
    # A loaded record keeps growing, and its tool points come from the file.
    q = model.random_configuration(rng)
    loaded.append_joint(25.0, q)
    assert len(loaded.t_joint) == 701
    np.testing.assert_allclose(loaded.tool_point[-1], model.tool_point(q), atol=1e-12)
    np.testing.assert_array_equal(loaded.tool_point[:700], record.tool_point)


def test_appends_keep_every_row_in_order(model):
    rng = np.random.default_rng(2)
    record = EpisodeRecord(GOAL, model=model)
    qs = np.array([model.random_configuration(rng) for _ in range(1000)])
    for k, q in enumerate(qs):
        record.append_joint(0.01 * k, q)
    np.testing.assert_array_equal(record.q, qs)
    np.testing.assert_array_equal(record.t_joint, 0.01 * np.arange(1000))
    with pytest.raises(ValueError, match='read-only'):
        record.q[0, 0] = 1.0


def test_tool_point_and_goal_distance_match_arm_model(model):
    rng = np.random.default_rng(3)
    record = EpisodeRecord(GOAL, urdf_path=default_urdf_path())
    assert record.n_segments == model.n_segments == 4
    qs = [np.zeros(7)] + [model.random_configuration(rng) for _ in range(50)]
    for k, q in enumerate(qs[:30]):
        record.append_joint(0.1 * k, q)
    assert record.tool_point.shape == (30, 3)       # computed lazily up to here
    for k, q in enumerate(qs[30:], start=30):
        record.append_joint(0.1 * k, q)
    expected = np.array([model.tool_point(q) for q in qs])
    np.testing.assert_allclose(record.tool_point, expected, atol=1e-12)
    np.testing.assert_allclose(record.goal_distance, np.linalg.norm(expected - GOAL, axis=1),
                               atol=1e-12)
    # The zero pose: the arm stands vertical with its tool at (0, 0, 0.899) m.
    np.testing.assert_allclose(record.tool_point[0], [0.0, 0.0, 0.899], atol=1e-9)
    np.testing.assert_allclose(record.goal_distance[0], np.hypot(0.65, 0.899 - 0.45), atol=1e-9)


def synthetic_record(model):
    """Return a record whose summary values are known by construction."""
    q_goal = np.array([-0.9, 0.8, 0.1, 1.2, -0.2, 0.5, 0.0])
    q_far = np.zeros(7)
    goal = model.tool_point(q_goal)
    assert np.linalg.norm(model.tool_point(q_far) - goal) > 0.05
    record = EpisodeRecord(goal, model=model, protective_distance=0.03)
    # Goal reached at 1.0 s but left again; reached for good from 2.0 s.
    for t, q in zip([0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0],
                    [q_far, q_far, q_goal, q_far, q_goal, q_goal, q_goal]):
        record.append_joint(t, q)
    S = record.n_segments
    t_ctrl = 0.5 * np.arange(20)                       # 0 .. 9.5 s
    flags = np.zeros(20, bool)
    flags[[2, 3, 4]] = True  # 1.0 -> 2.5 s (ends at the first clear sample)
    flags[[9, 10]] = True                              # 4.5 -> 5.5 s
    flags[[18, 19]] = True                             # 9.0 -> still active at 9.5 s
    for k, t in enumerate(t_ctrl):
        clearance = np.full(S, np.inf) if k < 2 else np.linspace(0.4, 0.7, S)
        if k == 3:
            clearance[1] = -0.01                       # the perceived minimum: CP2 at 1.5 s
        weights = np.full((S, 3), 1.0 / S)
        record.append_control(t, clearance, np.zeros((S, 3)), np.ones((S, 3)), weights,
                              np.zeros(3), flags[k], 0.0 if flags[k] else 1.0)
    rng = np.random.default_rng(4)
    true = rng.uniform(0.2, 1.0, (20, S))
    true[:3] = np.inf
    true[7, 2] = 0.05                                  # the true minimum: CP3 at t_truth[7]
    t_truth = 0.3 * np.arange(20) + 0.1                # 0.1 .. 5.8 s
    for t, row in zip(t_truth, true):
        record.append_truth(t, row)
    return record, t_truth


def test_summary_matches_hand_computed_values(model):
    record, t_truth = synthetic_record(model)
    summary = record.summary()
    text = json.dumps(summary, allow_nan=False)        # raises on NaN / inf
    assert json.loads(text) == summary
    assert summary['goal_reached'] is True
    assert summary['time_to_goal'] == pytest.approx(2.0)
    assert summary['goal_reached_at'] == pytest.approx(2.0)
    assert summary['final_goal_distance'] < 1e-12
    assert summary['min_true_clearance'] == pytest.approx(0.05)
    assert summary['min_true_clearance_segment'] == 'CP3'
    assert summary['min_true_clearance_time'] == pytest.approx(t_truth[7])
    assert summary['min_perceived_clearance'] == pytest.approx(-0.01)
    assert summary['min_perceived_clearance_segment'] == 'CP2'
    assert summary['min_perceived_clearance_time'] == pytest.approx(1.5)
    stops = summary['protective_stops']
    assert stops['count'] == 3
    np.testing.assert_allclose(stops['intervals'], [[1.0, 2.5], [4.5, 5.5], [9.0, 9.5]])
    assert stops['total_duration'] == pytest.approx(1.5 + 1.0 + 0.5)
    assert stops['open_at_end'] is True
    assert summary['start_time'] == 0.0 and summary['end_time'] == pytest.approx(9.5)
    assert summary['duration'] == pytest.approx(9.5)
    assert summary['samples'] == {'joint': 7, 'control': 20, 'truth': 20}


def test_summary_goal_not_reached_and_explicit_start(model):
    record = EpisodeRecord(GOAL, model=model, start_time=-1.0)
    record.append_joint(0.0, np.zeros(7))
    record.append_joint(1.0, np.zeros(7))
    summary = record.summary()
    assert summary['goal_reached'] is False
    assert summary['time_to_goal'] is None and summary['goal_reached_at'] is None
    assert summary['final_goal_distance'] == pytest.approx(np.hypot(0.65, 0.449))
    assert summary['duration'] == pytest.approx(2.0)
    # Everything unknown is null, never NaN or inf.
    assert summary['min_true_clearance'] is None and summary['min_perceived_clearance'] is None
    assert summary['protective_stops'] == {'count': 0, 'total_duration': 0.0, 'intervals': [],
                                           'open_at_end': False}
    json.dumps(summary, allow_nan=False)
    empty = EpisodeRecord(GOAL, model=model).summary()
    assert empty['duration'] == 0.0 and empty['final_goal_distance'] is None
    json.dumps(empty, allow_nan=False)


def test_bad_input_is_rejected_with_a_clear_message(model):
    record = EpisodeRecord(GOAL, model=model)
    S = record.n_segments
    good = dict(clearance=np.ones(S), control_points=np.zeros((S, 3)), forces=np.zeros((S, 3)),
                weights=np.zeros((S, 3)), reaction_force=np.zeros(3), protective_stop=False,
                speed_scale=1.0)
    with pytest.raises(ValueError, match=r'q must have shape \(7,\)'):
        record.append_joint(0.0, np.zeros(6))
    with pytest.raises(ValueError, match='q must be finite'):
        record.append_joint(0.0, [0, 0, np.nan, 0, 0, 0, 0])
    with pytest.raises(ValueError, match='joint stamp must be finite'):
        record.append_joint(np.inf, np.zeros(7))
    record.append_joint(1.0, np.zeros(7))
    with pytest.raises(ValueError, match='joint stamps must not decrease'):
        record.append_joint(0.5, np.zeros(7))
    with pytest.raises(ValueError, match='clearance must not hold NaN'):
        record.append_control(0.0, **{**good, 'clearance': np.full(S, np.nan)})
    with pytest.raises(ValueError, match='-inf'):
        record.append_control(0.0, **{**good, 'clearance': np.full(S, -np.inf)})
    with pytest.raises(ValueError, match=r'forces must have shape \(4, 3\)'):
        record.append_control(0.0, **{**good, 'forces': np.zeros((3, 3))})
    with pytest.raises(ValueError, match=r'weights must lie in \[0, 1\]'):
        record.append_control(0.0, **{**good, 'weights': np.full((S, 3), 2.0)})
    with pytest.raises(ValueError, match='speed_scale'):
        record.append_control(0.0, **{**good, 'speed_scale': 1.5})
    with pytest.raises(ValueError, match='true_clearance must not hold NaN'):
        record.append_truth(0.0, np.full(S, np.nan))
    with pytest.raises(ValueError, match=r'goal must have shape \(3,\)'):
        EpisodeRecord([0.0, 1.0], model=model)
    with pytest.raises(ValueError, match='n_segments'):
        EpisodeRecord(GOAL, n_segments=0)
    assert len(record) == 1                            # nothing bad was stored


def decode_png(path):
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert image is not None, f'{path} is not a readable image'
    return image


def test_figure12_writes_every_panel_as_a_non_blank_png(tmp_path, model):
    record, _ = synthetic_record(model)
    paths = figure12(record, tmp_path / 'plots')
    expected = [f'{stem}.png' for stem, _ in PANELS] + ['figure12.png']
    assert [p.name for p in paths] == expected
    assert all(p.parent == tmp_path / 'plots' for p in paths)
    for path in paths:
        image = decode_png(path)
        height, width = image.shape[:2]
        assert width >= 600 and height >= 350, (path.name, image.shape)
        colors = np.unique(image.reshape(-1, 3), axis=0)
        assert len(colors) > 20, path.name             # lines, text and shading, not one colour
        assert image.std() > 5.0, path.name
    overview = decode_png(paths[-1])
    assert overview.shape[0] > overview.shape[1]        # the 4 x 2 grid of panels


def test_figure12_with_joint_states_only(tmp_path, model):
    record = EpisodeRecord(GOAL, model=model)
    for k in range(20):
        record.append_joint(0.1 * k, np.full(7, 0.02 * k))
    paths = figure12(record, tmp_path)
    assert len(paths) == len(PANELS) + 1
    for path in paths:
        assert decode_png(path).std() > 5.0
    with pytest.raises(ValueError, match='EpisodeRecord'):
        figure12({'t': []}, tmp_path)


def scene_pixels(frame):
    """Return the frame below the caption band, as int16 RGB."""
    return frame[CAPTION_HEIGHT + 2:, :, :3].astype(np.int16)


def test_render_episode_frame_count_and_the_arm_moves(tmp_path, model):
    size = (320, 240)
    t = np.linspace(0.0, 1.2, 61)
    q_move = np.zeros((61, 7))
    q_move[:, 1] = np.linspace(0.0, 0.9, 61)          # shoulder pitch: the arm swings over
    q_move[:, 3] = np.linspace(0.0, 0.8, 61)
    moving = render_episode(t, q_move, out_path=tmp_path / 'moving.gif', fps=5, size=size,
                            goal=GOAL, people=[])
    still = render_episode(t, np.zeros((61, 7)), out_path=tmp_path / 'still.gif', fps=5, size=size,
                           people=[])
    expected_frames = len(frame_times(0.0, 1.2, 5))
    assert expected_frames == 7                          # 0, 0.2, ..., 1.2 s
    frames = iio.imread(moving, index=None)
    still_frames = iio.imread(still, index=None)
    assert frames.shape[:3] == (7, size[1], size[0])
    assert still_frames.shape[:3] == (7, size[1], size[0])
    assert moving.stat().st_size < 1_000_000
    # With the arm still, the scene below the caption does not change at all.
    assert not np.any(scene_pixels(still_frames[0]) != scene_pixels(still_frames[-1]))
    # With the arm moving, it does, and only where the arm is (its joints' projected box).
    changed = np.any(np.abs(scene_pixels(frames[0]) - scene_pixels(frames[-1])) > 30, axis=2)
    assert changed.sum() > 300
    joints = np.vstack([model.joint_positions(q_move[0]), model.joint_positions(q_move[-1]),
                        model.tool_point(q_move[0])[None], model.tool_point(q_move[-1])[None]])
    uv = View().project(joints, size)
    margin = 25
    rows, cols = np.nonzero(changed)
    rows = rows + CAPTION_HEIGHT + 2
    inside = ((cols >= uv[:, 0].min() - margin) & (cols <= uv[:, 0].max() + margin)
              & (rows >= uv[:, 1].min() - margin) & (rows <= uv[:, 1].max() + margin))
    assert inside.mean() > 0.95
    # Consecutive frames differ step by step while the arm moves.
    steps = [np.any(np.abs(scene_pixels(a) - scene_pixels(b)) > 30, axis=2).sum()
             for a, b in zip(frames[:-1], frames[1:])]
    assert min(steps) > 20


def test_render_shows_the_scripted_person_and_the_record(tmp_path, model):
    # Near the paper scenario's closest approach (28 s) the person stands next to the arm.
    size = (320, 240)
    t = np.array([27.0, 27.4])
    q = np.zeros((2, 7))
    with_person = iio.imread(render_episode(t, q, out_path=tmp_path / 'person.gif', fps=5,
                                            size=size),
                             index=None)
    nobody = iio.imread(render_episode(t, q, out_path=tmp_path / 'nobody.gif', fps=5, size=size,
                                       people=[]),
                        index=None)
    assert with_person.shape[0] == nobody.shape[0] == 3

    def blue(frame):  # the person's colour (0.25, 0.45, 0.85), shaded
        rgb = scene_pixels(frame)
        return int(np.sum((rgb[:, :, 2] > rgb[:, :, 0] + 60) & (rgb[:, :, 2] > rgb[:, :, 1] + 30)))

    assert blue(with_person[0]) > 500 and blue(nobody[0]) == 0
    # render_record: the joint stream, goal and clearance of a record.
    record = EpisodeRecord(GOAL, model=model)
    for k in range(11):
        record.append_joint(0.1 * k, np.full(7, 0.05 * k))
        record.append_truth(0.1 * k, np.full(4, 0.5 - 0.01 * k))
    frames = iio.imread(
        render_record(record, tmp_path / 'record.gif', fps=10, size=size, people=[]), index=None)
    assert frames.shape[0] == 11
    with pytest.raises(ValueError, match='must end in .gif'):
        render_episode(t, q, out_path=tmp_path / 'x.mp4')
    with pytest.raises(ValueError, match=r'q must have shape \(T, 7\)'):
        render_episode(t, np.zeros((3, 7)), out_path=tmp_path / 'x.gif')
    with pytest.raises(ValueError, match='fps'):
        render_episode(t, q, out_path=tmp_path / 'x.gif', fps=0)
