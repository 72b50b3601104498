"""The replay's ROS-free parts: the reader process's wire format (one encode / decode pair),
the three ways of reading ahead, and the playback loop (bagio.player.Player) at max rate,
with fake publishers and an injected clock: no ROS graph, no sleeping."""
from __future__ import annotations

import io

import pytest

from cmlf_ros.bagio import wire
from cmlf_ros.bagio.playback_clock import PlaybackClock
from cmlf_ros.bagio.player import Player, publish_with_backpressure
from cmlf_ros.bagio.prefetch import InlineSource, ThreadPrefetch, open_source
from cmlf_ros.bagio.reader import BagReader
from test_replay_util import T0, write_test_bag


def test_wire_batch_round_trip_and_damage():
    names = ["/a", "/b/c"]
    msgs = [(1, T0, b"xyz"), (0, T0 + 5, b""), (1, -3, bytes(range(256)) * 3)]
    out = io.BytesIO()
    wire.write_frame(out, wire.CONTROL, wire.encode_control("topics", names))
    wire.write_frame(out, wire.BATCH, wire.encode_batch(msgs))
    buf = io.BytesIO(out.getvalue())

    def read(n):
        b = buf.read(n)
        if len(b) < n:
            raise EOFError
        return b

    kind, body = wire.read_frame(read)
    assert kind == wire.CONTROL and wire.decode_control(body) == ("topics", names)
    kind, body = wire.read_frame(read)
    assert kind == wire.BATCH
    assert wire.decode_batch(body, names) == [(names[i], t, raw) for i, t, raw in msgs]
    with pytest.raises(EOFError):
        wire.read_frame(read)
    with pytest.raises(ValueError, match="cut short|payloads take"):
        wire.decode_batch(body[:-10], names)
    assert wire.decode_batch(wire.encode_batch([]), names) == []


def _bag_messages(path, **kw):
    with BagReader(path) as bag:
        return list(bag.messages(**kw)), bag


@pytest.mark.parametrize("reader", ["process", "thread", "inline"])
def test_every_reader_yields_what_the_bag_holds(tmp_path, reader):
    write_test_bag(tmp_path / "b", seconds=0.5)
    with BagReader(tmp_path / "b") as bag:
        expected = list(bag.messages(["/chatter", "/tactile/left/state"], None, T0 + 100_000_000, None))
        warned = []
        src = open_source(bag, reader, ["/chatter", "/tactile/left/state"], T0 + 100_000_000, None,
                          lambda: False, max_rate=False, warn=warned.append)
        src.prime()
        got = [(t, s, bytes(r)) for t, s, r in src]
        src.close()
    assert got == [(t, s, bytes(r)) for t, s, r in expected] and len(got) > 100
    assert src.error is None and not warned


class Clock:
    """Monotonic ns that advance 1 us per reading."""

    def __init__(self):
        self.ns = 10**12

    def __call__(self) -> int:
        self.ns += 1000
        return self.ns


def _player(msgs, loop=False, stop_after=None, refuse=0, clock=None):
    clock = clock or Clock()
    sent: list[tuple[str, bytes]] = []
    refusals = [refuse]

    def pub_for(topic):
        def publish(raw):
            if refusals[0]:
                refusals[0] -= 1
                raise RuntimeError("cannot publish data")
            sent.append((topic, raw))
        return publish

    topics = sorted({m[0] for m in msgs})
    sleeps: list[float] = []
    player = Player(PlaybackClock(msgs[0][1], rate=0.0, time_fn=clock), {t: pub_for(t) for t in topics},
                    open_source=lambda: InlineSource(msgs), start_ns=msgs[0][1], loop=loop,
                    should_stop=lambda: stop_after is not None and len(sent) >= stop_after,
                    refused=lambda e: "cannot publish" in str(e), time_fn=clock, sleep=sleeps.append)
    return player, sent, sleeps


def test_player_publishes_every_message_in_order_at_max_rate():
    msgs = [("/a" if i % 3 else "/b", T0 + i * 1000, bytes([i])) for i in range(50)]
    player, sent, _ = _player(msgs)
    st = player.run()
    assert sent == [(t, r) for t, _, r in msgs]
    assert (st.count, st.loops, st.dropped) == (50, 1, 0) and st.elapsed_s > 0
    doc = st.as_dict("bag", 1.0, T0, 0.0, [], False)
    assert doc["messages"] == 50 and doc["timing_error_ms"]["n"] == 0    # max rate: nothing is due


def test_player_loops_until_stopped():
    msgs = [("/a", T0 + i, bytes([i])) for i in range(10)]
    player, sent, _ = _player(msgs, loop=True, stop_after=25)
    st = player.run()
    assert len(sent) == 25 and sent[:10] == sent[10:20] and st.loops == 3


def test_refused_publish_is_retried_not_lost():
    msgs = [("/a", T0 + i, bytes([i])) for i in range(5)]
    player, sent, sleeps = _player(msgs, refuse=3)
    st = player.run()
    assert [r for _, r in sent] == [bytes([i]) for i in range(5)] and st.dropped == 0
    assert st.publish_waits["/a"][1] == 3 and len(sleeps) == 3


def test_backpressure_gives_up_after_its_limit():
    clock = Clock()
    waits = [0, 0]

    def refuse(raw):
        clock.ns += 10**9          # every attempt takes a second
        raise RuntimeError("cannot publish data")

    assert not publish_with_backpressure(refuse, b"x", lambda e: True, lambda: False, waits, limit_s=5.0,
                                         time_fn=clock, sleep=lambda s: None)
    assert 4 <= waits[1] <= 6
    with pytest.raises(RuntimeError, match="other"):
        publish_with_backpressure(lambda raw: (_ for _ in ()).throw(RuntimeError("other")), b"x",
                                  lambda e: "cannot publish" in str(e), lambda: False, [0, 0])


def test_thread_prefetch_hands_over_a_read_error():
    def broken():
        yield ("/a", T0, b"1")
        raise OSError("disk gone")

    src = ThreadPrefetch(broken())
    src.prime()
    list(src)
    src.close()
    assert isinstance(src.error, OSError) and "disk gone" in str(src.error)
