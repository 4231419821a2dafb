"""The distributed summary's deadline figures, from the robot's status metrics."""

from upaa.services.runs.distributed import latency_fields


def test_misses_while_running_are_a_ratio_and_the_others_a_count():
    m = {"misses": 30.0, "running_misses": 5.0, "running_ticks": 1000.0, "e2e_p50_us": 800.0}
    f = latency_fields(m)
    assert f["deadline_miss_ratio"] == 0.005 and f["startup_missed_ticks"] == 25
    assert f["e2e_latency_us"] == {"p50": 800.0, "p99": None, "p99.9": None, "max": None}


def test_a_robot_that_did_not_answer_gives_unknown_figures_not_zero_misses():
    f = latency_fields(None)
    assert f["deadline_miss_ratio"] is None and f["startup_missed_ticks"] is None
    assert set(f["e2e_latency_us"]) == {"p50", "p99", "p99.9", "max"}
    assert all(v is None for v in f["e2e_latency_us"].values())
    assert latency_fields({})["deadline_miss_ratio"] == 0.0  # the control: an answer with no misses
