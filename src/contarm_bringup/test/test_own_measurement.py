"""own_measurement: a run judged from recorded streams, against values worked out by hand."""
import numpy as np
import pytest

from contarm_bringup.own_measurement import largest_gap, point_errors, received_at, run_commands

PLANNED = np.array([[0.0, 0.0, 0.5], [0.01, 0.0, 0.5], [0.02, 0.0, 0.5]])
STAMPS = np.array([10.00, 10.03, 10.06])   # [s] the commands of three points, 30 ms apart


def test_each_point_is_judged_by_the_latest_sample_its_command_produced():
    samples = np.array([10.01, 10.025, 10.03, 10.055, 10.20])    # the last is after the run: ignored
    positions = np.array([[0.5, 0.0, 0.5],       # point 0, not its latest
                          [0.001, 0.002, 0.5],   # point 0's latest: (1, 2, 0) mm off
                          [0.9, 0.9, 0.9],       # stamped at t_1: point 1 (at or before), not its latest
                          [0.013, -0.001, 0.499],  # point 1's latest: (3, -1, -1) mm off
                          [0.0, 0.0, 0.0]])
    errors = point_errors(STAMPS, PLANNED, samples[::-1], positions[::-1], dt=0.03)   # any order
    assert np.allclose(errors.error[0], [0.001, 0.002, 0.0])
    assert np.allclose(errors.error[1], [0.003, -0.001, -0.001])
    assert np.all(np.isnan(errors.error[2])) and errors.points_unmeasured == 1
    assert np.allclose(errors.max_abs(), [0.003, 0.002, 0.001])
    assert np.allclose(errors.max_abs(from_point=1), [0.003, 0.001, 0.001])
    assert np.all(np.isnan(errors.max_abs(from_point=2)))
    assert np.allclose(errors.rms(), np.sqrt([(1e-6 + 9e-6) / 2, (4e-6 + 1e-6) / 2, 1e-6 / 2]))
    # numpy's linear interpolation between the two measured points by hand: |e| x 1, 3 mm -> 50 % 2, 90 % 2.8
    assert np.allclose(errors.percentile_abs(50), [0.002, 0.0015, 0.0005])
    assert np.allclose(errors.percentile_abs(90), [0.0028, 0.0019, 0.0009])
    assert np.allclose(errors.percentile_abs(100), errors.max_abs())
    with pytest.raises(ValueError, match="q must be"):
        errors.percentile_abs(101)
    assert np.allclose(errors.times, [0.0, 0.03, 0.06]) and errors.sample_stamps[1] == 10.055


def test_the_last_point_has_a_sample_time_and_non_finite_samples_do_not_count():
    samples = np.array([10.089, 10.0901, 10.07])
    positions = np.array([[0.021, 0.0, 0.5], [0.03, 0.0, 0.5], [np.nan, 0.0, 0.5]])
    errors = point_errors(STAMPS, PLANNED, samples, positions, dt=0.03)
    assert np.allclose(errors.error[2], [0.001, 0.0, 0.0])    # 10.0901 is past t_2 + dt; the NaN is skipped
    assert errors.points_unmeasured == 2


def test_a_run_is_found_in_the_recorded_stream_by_its_first_stamp():
    stream = np.array([9.94, 9.97, 10.00, 10.03, 10.06, 10.09])
    assert np.allclose(run_commands(stream, 10.00, 3), STAMPS)
    with pytest.raises(ValueError, match="no recorded command"):
        run_commands(stream, 10.015, 3)
    with pytest.raises(ValueError, match="2 of the run's 3"):
        run_commands(stream, 10.06, 3)


def test_bad_input_is_refused_and_gaps_are_by_arrival():
    with pytest.raises(ValueError, match="increase"):
        point_errors(STAMPS[::-1], PLANNED, [], np.zeros((0, 3)), 0.03)
    with pytest.raises(ValueError, match="one command stamp"):
        point_errors(STAMPS[:2], PLANNED, [], np.zeros((0, 3)), 0.03)
    with pytest.raises(ValueError, match="dt"):
        point_errors(STAMPS, PLANNED, [], np.zeros((0, 3)), 0.0)
    assert largest_gap([0.0, 0.03, 0.075, 0.09]) == pytest.approx(0.045)
    assert largest_gap([1.0]) == 0.0


def test_a_command_arrives_when_the_reader_received_it_else_when_it_was_written():
    # rclpy's message info [ns]: the reader's reception instant first, the writer's as the fallback
    info = {"source_timestamp": 1_798_083_754_005_949_201, "received_timestamp": 1_798_083_754_006_095_605,
            "publication_sequence_number": 1, "reception_sequence_number": None}
    assert received_at(info) == pytest.approx(1_798_083_754.006095605, abs=1e-6)
    fallback = received_at({**info, "received_timestamp": 0})
    assert fallback == pytest.approx(1_798_083_754.005949201, abs=1e-6)
    with pytest.raises(ValueError, match="no reception or source timestamp"):
        received_at({"source_timestamp": 0, "received_timestamp": 0})
