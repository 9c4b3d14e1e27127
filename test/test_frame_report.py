"""
FrameReport (nodes/frame_report.py).

when the statistics line is due, what it says, and the diagnostics status, driven with plain
steady-clock seconds; and the DiagnosticStatus built from it.
"""
from __future__ import annotations

from mvee_avoidance.ros import conversions
from mvee_avoidance.nodes.frame_stats import FrameStats
from mvee_avoidance.nodes.frame_report import (NO_FRAMES_WARNING, QUIET_PERIOD, REPORT_PERIOD,
                                               FrameReport)

START = 100.0       # steady seconds when the node started


def test_the_periods_are_the_documented_ones():
    assert (REPORT_PERIOD, QUIET_PERIOD, NO_FRAMES_WARNING) == (10.0, 2.0, 5.0)


def test_a_line_comes_after_a_quiet_spell_with_the_processing_times_and_only_when_there_is_news():
    stats = FrameStats(period=0.5)
    report = FrameReport(stats, START)
    assert report.due_line(START + 5.0) is None                          # nothing came: no line
    report.frame_taken(START + 1.0, 'camera')
    stats.receive(20.0)
    stats.process()
    report.frame_processed(0.010)
    report.frame_processed(0.030)
    assert report.due_line(START + 2.5) is None  # 1.5 s after the frame: not quiet yet
    line = report.due_line(START + 3.0)                                  # 2.0 s: quiet
    assert line == ('1 of 1 frames processed; 0 lost (gaps in the stamps at a 500.0 ms camera '
                    'period), '
                    '0 superseded by a newer frame, 0 dropped; last 3.0 s: 2 frames processed, '
                    'median 20.0 ms, max 30.0 ms per frame')
    assert report.processing_times == [] and report.last_line == START + 3.0
    assert report.due_line(START + 30.0) is None                         # no news since
    assert report.due_line(START + 30.0, final=True) == 'at shutdown: ' + stats.summary()


def test_while_frames_keep_coming_a_line_every_report_period():
    stats = FrameStats(period=0.5)
    report = FrameReport(stats, START)
    for k in range(1, 20):                       # a frame every 0.5 s up to 9.5 s: never quiet
        report.frame_taken(START + 0.5 * k, 'camera')
        stats.receive(0.5 * k)
        assert report.due_line(START + 0.5 * k) is None, k
    report.frame_taken(START + 10.0, 'camera')
    stats.receive(10.0)
    # 10 s since the start
    assert report.due_line(START + 10.0).startswith('0 of 20 frames processed; 0 lost')
    report.frame_taken(START + 10.5, 'camera')
    stats.receive(10.5)
    assert report.due_line(START + 10.5) is None


def test_the_status_level_and_message_from_the_frames_since_the_last_status():
    stats = FrameStats(period=0.5)
    report = FrameReport(stats, START)
    status = report.status(START + 1.0)
    assert (status.level, status.message) == ('WARN', 'no depth frame received yet')
    report.frame_taken(START + 1.5, 'camera_depth_optical_frame')
    stats.receive(30.0)
    stats.receive(30.5)
    status = report.status(START + 2.0)
    assert (status.level,
            status.message) == ('ERROR', '2 frames received since the last status, none processed')
    assert status.hardware_id == 'camera_depth_optical_frame'
    # a frame processed, one superseded: some were not processed since the last status
    stats.receive(31.0)
    stats.process()
    stats.supersede()
    status = report.status(START + 2.5)
    assert (status.level, status.message) == ('WARN',
                                              '1 frames not processed since the last status')
    report.frame_taken(START + 3.0, 'camera_depth_optical_frame')
    stats.receive(31.5)
    stats.process()
    report.frame_processed(0.004)
    report.frame_processed(0.008)
    status = report.status(START + 3.5)
    assert (status.level, status.message) == ('OK', 'every frame processed')
    assert status.values['frames received'] == 4 and status.values['frames processed'] == 2
    assert status.values['frames superseded'] == 1 \
        and status.values['camera period (ms)'] == '500.00'
    assert status.values['last frame stamp (s)'] == '31.500000'
    assert status.values['processing median (ms)'] == '6.0'
    # nothing for 6 s after the last frame
    status = report.status(START + 9.0)
    assert (status.level, status.message) == ('WARN', 'no depth frame for 6 s')


def test_since_first_frame():
    report = FrameReport(FrameStats(), START)
    assert report.since_first_frame(START + 1.0) is None
    report.frame_taken(START + 1.0, '')
    report.frame_taken(START + 2.0, '')
    assert report.since_first_frame(START + 4.0) == 3.0


def test_the_diagnostic_status_message():
    from diagnostic_msgs.msg import DiagnosticStatus
    stats = FrameStats(period=0.5)
    report = FrameReport(stats, START)
    report.frame_taken(START + 1.0, 'cam')
    stats.receive(1.0)
    stats.drop('image')
    msg = conversions.diagnostic_status('perception_node: depth frames',
                                        *report.status(START + 1.5))
    assert msg.level == DiagnosticStatus.ERROR and msg.name == 'perception_node: depth frames'
    assert msg.message == '1 frames received since the last status, none processed' \
        and msg.hardware_id == 'cam'
    values = {kv.key: kv.value for kv in msg.values}
    assert values['frames dropped'] == '1' and values['dropped: image'] == '1' \
        and values['frames waiting'] == '0'
    assert [kv.key for kv in msg.values][:2] == ['frames sent (received + lost)',
                                                 'frames received']
