"""PlaybackClock / playback_window: ROS-free pacing, with a fake monotonic clock."""
import threading
import time

import pytest

from cmlf_ros.bagio.playback_clock import PlaybackClock, percentile, playback_window

S = 1_000_000_000


class FakeTime:
    def __init__(self):
        self.t = 5 * S

    def __call__(self):
        return self.t


def test_rate_maps_bag_to_wall():
    ft = FakeTime()
    c = PlaybackClock(100 * S, rate=2.0, time_fn=ft)
    assert c.wall_for(100 * S) == 5 * S
    assert c.wall_for(102 * S) == 6 * S  # 2 s of bag in 1 s of wall
    ft.t += S // 2
    assert c.now() == 101 * S


def test_pause_freezes_and_resume_continues():
    ft = FakeTime()
    c = PlaybackClock(0, rate=1.0, time_fn=ft)
    ft.t += 2 * S
    assert c.pause() and not c.pause()
    ft.t += 10 * S
    assert c.now() == 2 * S and c.wall_for(3 * S) is None
    assert c.resume() and not c.resume()
    ft.t += S
    assert c.now() == 3 * S


def test_set_rate_reanchors_without_jump():
    ft = FakeTime()
    c = PlaybackClock(0, rate=1.0, time_fn=ft)
    ft.t += 4 * S
    c.set_rate(0.5)
    assert c.now() == 4 * S
    ft.t += 2 * S
    assert c.now() == 5 * S
    c.set_rate(0)  # max rate: follows advance()
    assert c.max_rate
    c.advance(9 * S)
    assert c.now() == 9 * S
    c.set_rate(1.0)
    ft.t += S
    assert c.now() == 10 * S
    with pytest.raises(ValueError):
        c.set_rate(-1)


def test_start_paused_and_jump():
    ft = FakeTime()
    c = PlaybackClock(7 * S, paused=True, time_fn=ft)
    ft.t += 3 * S
    assert c.now() == 7 * S
    c.jump(2 * S)
    c.resume()
    ft.t += S
    assert c.now() == 3 * S


def test_wait_until_real_time_and_deadline():
    c = PlaybackClock(0, rate=4.0)
    t0 = time.monotonic()
    assert c.wait_until(S // 5)  # 0.2 s of bag at 4x = 50 ms
    assert 0.045 < time.monotonic() - t0 < 0.5
    assert not c.wait_until(100 * S, wall_deadline_ns=time.monotonic_ns() + 20_000_000)


def test_wait_until_wakes_on_resume_and_stop():
    c = PlaybackClock(0, rate=1.0, paused=True)
    threading.Timer(0.1, c.resume).start()
    t0 = time.monotonic()
    assert c.wait_until(0)
    assert 0.08 < time.monotonic() - t0 < 1.0
    stop = [False]
    c.pause()

    def later():
        stop[0] = True
        c.wake()
    threading.Timer(0.05, later).start()
    assert not c.wait_until(S, should_stop=lambda: stop[0])


def test_max_rate_never_waits():
    c = PlaybackClock(0, rate=0)
    t0 = time.monotonic()
    assert c.wait_until(10**6 * S)
    assert time.monotonic() - t0 < 0.05


def test_playback_window():
    w = playback_window(10 * S, 20 * S, 2.5, 3.0)
    assert (w.start_ns, w.stop_ns) == (12_500_000_000, 15_500_000_000)
    assert w.contains(12_500_000_000) and not w.contains(15_500_000_000)
    w = playback_window(10 * S, 20 * S)
    assert (w.start_ns, w.stop_ns) == (10 * S, None)
    w = playback_window(10 * S, 20 * S, 30.0)  # past the end: empty
    assert not w.contains(25 * S) and not w.contains(40 * S)
    with pytest.raises(ValueError):
        playback_window(0, 1, -1.0)


def test_percentile():
    assert percentile([3, 1, 2], 50) == 2
    assert percentile(range(101), 99) == 99
