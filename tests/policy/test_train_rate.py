"""The trainer's steady-state rate (the last third of the steps, what LeRobot's log window
reports) leaves the first steps out."""

from finevla_policy.train import _tail_rate


def test_tail_rate_skips_the_slow_first_steps():
    # a slow first step (10 s), then 1 step/s, then 2 steps/s in the last third
    stamps = [10.0, 11.0, 12.0, 13.0, 13.5, 14.0]
    assert _tail_rate(stamps) == 2 / (14.0 - 13.0)
    assert _tail_rate(stamps[:2]) == 0.0  # too few steps for a window
    assert _tail_rate([1.0, 2.0, 4.0]) == 1 / 2.0
