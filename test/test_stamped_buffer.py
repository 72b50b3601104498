"""StampedBuffer: lookups by stamp regardless of arrival order, bounded size."""
import pytest

from cmlf_ros.core.stamped_buffer import StampedBuffer


def test_latest_at_or_before_with_out_of_order_arrival():
    b = StampedBuffer(maxlen=10)
    for t in (30, 10, 20):
        b.add(t, f"v{t}")
    assert b.at_or_before(9) is None
    assert b.at_or_before(10) == (10, "v10")
    assert b.at_or_before(29) == (20, "v20")
    assert b.at_or_before(10**12) == (30, "v30")
    assert b.latest() == (30, "v30")


def test_bounded_drops_oldest():
    b = StampedBuffer(maxlen=3)
    for t in range(6):
        b.add(t, t)
    assert len(b) == 3
    assert b.at_or_before(2) is None and b.at_or_before(3) == (3, 3)
    with pytest.raises(ValueError, match="maxlen"):
        StampedBuffer(0)


def test_drop_before_forgets_old_entries_only():
    b = StampedBuffer(maxlen=100)
    for t in (10, 20, 30, 40):
        b.add(t, t)
    assert b.drop_before(30) == 2
    assert b.at_or_before(29) is None and b.at_or_before(30) == (30, 30)
