"""The shared-memory channels of the two-process service (hpfc_hil/service/shm_ring.py,
shm_mailbox.py): the ring's order, wrap-around, late readers and losses counted, a record
under rewrite never returned, across two real processes too; the mailbox's property:
every request accepted gets exactly one verdict, matched by its sequence number, and a
stop gets through whatever is queued."""

from __future__ import annotations

import itertools
import os
import struct
import sys
import textwrap
import time

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hpfc_hil.service.shm_mailbox import (
    MESSAGE_BYTES,
    REQUEST,
    MailboxClient,
    MailboxNames,
    create_mailbox,
)
from hpfc_hil.service.shm_ring import ShmBlock, ShmLayoutError, ShmRing

_names = itertools.count()


def name() -> str:
    return f"hpfc-test-{os.getpid()}-{next(_names)}"


@pytest.fixture
def ring():
    made = []

    def make(capacity=8, size=16, lossless=False):
        r = ShmRing.create(name(), size, capacity, lossless)
        made.append(r)
        return r

    yield make
    for r in made:
        r.close()


def rec(i: int, size: int = 16) -> bytes:
    return struct.pack("<Q", i) * (size // 8)


def test_records_arrive_in_order_zero_filled_to_the_record_size(ring):
    w = ring(capacity=4, size=16)
    r = ShmRing.attach(w.name)
    try:
        assert w.push(b"ab") and w.push(rec(7))
        assert r.available == 2
        assert r.pop() == b"ab" + bytes(14)
        assert r.pop() == rec(7)
        assert r.pop() is None and r.dropped == 0 and w.written == 2
    finally:
        r.close()


def test_wrap_around_with_a_reader_that_keeps_up(ring):
    w = ring(capacity=8)
    r = ShmRing.attach(w.name)
    try:
        got = []
        for i in range(50):  # six times round the ring
            w.push(rec(i))
            got.append(r.pop())
        assert got == [rec(i) for i in range(50)] and r.dropped == 0
    finally:
        r.close()


def test_a_slow_reader_loses_the_oldest_and_counts_them(ring):
    w = ring(capacity=8)
    r = ShmRing.attach(w.name)
    try:
        for i in range(20):
            w.push(rec(i))
        assert r.drain() == [rec(i) for i in range(12, 20)]  # the newest 8 are still held
        assert r.dropped == 12
    finally:
        r.close()


def test_a_record_being_overwritten_is_skipped_and_counted_never_returned(ring):
    w = ring(capacity=4)
    for i in range(4):
        w.push(rec(i))
    r = ShmRing.attach(w.name)  # at the oldest: record 0
    try:
        w._begin()  # the writer has started record 4 over record 0's slot, not published it
        assert r.pop() == rec(1)
        assert r.dropped == 1
        w._publish()
        assert r.drain() == [rec(2), rec(3), bytes(16)]  # record 4's payload was never written
    finally:
        r.close()


class _RewriteDuringCopy:
    """A reader's buffer whose first slice read lets the writer begin the record that
    overwrites the slot being copied: the copy is then of a slot under rewrite."""

    def __init__(self, buf, writer):
        self.buf, self.writer, self.armed = buf, writer, True

    def __getitem__(self, key):
        if self.armed:
            self.armed = False
            self.writer._begin()  # after the reader's first stamp read, before its second
        return self.buf[key]


def test_a_slot_the_writer_begins_to_overwrite_during_the_copy_is_not_returned(ring):
    w = ring(capacity=4)
    for i in range(4):
        w.push(rec(i))
    r = ShmRing.attach(w.name)
    try:
        r._buf = _RewriteDuringCopy(r._buf, w)
        assert r.pop() == rec(1)  # record 0's copy straddled the rewrite: skipped
        assert r.dropped == 1
    finally:
        r._buf = r._buf.buf
        r.close()


def test_a_reader_that_attaches_late_starts_at_the_oldest_or_the_newest(ring):
    w = ring(capacity=4)
    for i in range(6):
        w.push(rec(i))
    old, new = ShmRing.attach(w.name, "oldest"), ShmRing.attach(w.name, "newest")
    try:
        w.push(rec(6))  # over record 2, the oldest held when ``old`` attached
        assert old.drain() == [rec(3), rec(4), rec(5), rec(6)] and old.dropped == 1
        assert new.drain() == [rec(6)]
    finally:
        old.close()
        new.close()
    with pytest.raises(ValueError, match="start = 'middle'; accepted: 'oldest', 'newest'"):
        ShmRing.attach(w.name, "middle")


def test_a_lossless_ring_refuses_when_full_and_never_overwrites(ring):
    w = ring(capacity=2, lossless=True)
    r = ShmRing.attach(w.name)
    try:
        assert w.push(rec(0)) and w.push(rec(1))
        assert not w.push(rec(2)) and w.refused == 1
        assert r.pop() == rec(0)
        assert w.push(rec(3))
        assert r.drain() == [rec(1), rec(3)] and r.dropped == 0
    finally:
        r.close()


def test_push_packed_writes_in_place(ring):
    w = ring(capacity=2, size=12)
    s = struct.Struct("<Id")
    r = ShmRing.attach(w.name)
    try:
        assert w.push_packed(s, 5, 2.5)
        assert s.unpack(r.pop()) == (5, 2.5)
        with pytest.raises(ValueError, match="record of 16 bytes; accepted: at most 12"):
            w.push_packed(struct.Struct("<QQ"), 1, 2)
        with pytest.raises(ValueError, match="record of 13 bytes; accepted: at most 12"):
            w.push(bytes(13))
    finally:
        r.close()


def test_a_segment_of_another_kind_or_size_is_refused(ring):
    b = ShmBlock.create(name(), 8)
    try:
        with pytest.raises(ShmLayoutError, match="is not an hpfc ring"):
            ShmRing.attach(b.name)
    finally:
        b.close()
    with pytest.raises(ValueError, match="accepted: record_size 1-65536, capacity 2-16777216"):
        ShmRing.create(name(), 16, 1)


def test_the_owner_removes_the_segment_when_it_closes():
    w = ShmRing.create(name(), 8, 2)
    n = w.name
    w.close()
    with pytest.raises(FileNotFoundError):
        ShmRing.attach(n)


_WRITER = textwrap.dedent(
    """
    import struct, sys
    from hpfc_hil.service.shm_ring import ShmRing
    r = ShmRing.attach(sys.argv[1])
    for i in range(int(sys.argv[2])):
        r.push_packed(struct.Struct("<8Q"), *([i] * 8))
    print("done", r.written, flush=True)
    """
)


def test_across_two_processes_no_record_is_torn_and_every_one_is_counted(ring, procs):
    """A writer process pushes 200 000 records of 64 bytes (8 copies of its index) as fast
    as it can into 64 slots; this process reads slowly. Every record read is whole (eight
    equal words) and newer than the one before, and read + dropped = written."""
    w = ring(capacity=64, size=64)
    reader = ShmRing.attach(w.name)
    n = 200_000
    try:
        p = procs.spawn([sys.executable, "-c", _WRITER, w.name, str(n)])
        last, got = -1, 0
        while True:
            finished = p.popen.poll() is not None  # before the drain: then an empty one is the end
            batch = reader.drain(limit=50)
            for raw in batch:
                words = struct.unpack("<8Q", raw)
                assert len(set(words)) == 1, words  # not torn
                assert words[0] > last
                last = words[0]
                got += 1
            if not batch and finished:
                break
        assert p.wait(60) == 0, p.log()
        assert reader.drain() == []
        assert w.written == n and got + reader.dropped == n
        assert got > 0
    finally:
        reader.close()


def test_a_writer_killed_mid_write_leaves_a_block_the_next_writer_repairs():
    b = ShmBlock.create(name(), 8)
    r = ShmBlock.attach(b.name)
    try:
        s = struct.Struct("<Q")
        b.write_packed(s, 1)
        b._seq[0] += 1  # killed between "odd" and "even"
        assert r.read(tries=3) is None
        b.write_packed(s, 2)  # a writer that carries on does not invert the lock
        assert s.unpack(r.read()) == (2,)
        b._seq[0] += 1
        assert b.repair() and not b.repair()
        assert s.unpack(r.read()) == (2,)
    finally:
        r.close()
        b.close()


def test_a_block_reads_whole_or_not_at_all():
    b = ShmBlock.create(name(), 16)
    r = ShmBlock.attach(b.name)
    try:
        s = struct.Struct("<Qd")
        b.write_packed(s, 3, 1.5)
        assert s.unpack(r.read()) == (3, 1.5) and r.writes == 1
        b._seq[0] += 1  # a write under way (odd)
        assert r.read(tries=5) is None and r.torn_retries == 5
    finally:
        r.close()
        b.close()


# --- the mailbox --------------------------------------------------------------------------


@pytest.fixture
def mailbox():
    prefix = name()
    server = create_mailbox(prefix, capacity=4)
    client = MailboxClient.attach(MailboxNames.for_prefix(prefix))
    yield server, client
    client.close()
    server.close()


_op = st.one_of(
    st.tuples(st.just("submit"), st.sampled_from(["position", "force_on", "tref"]), st.integers(0, 6)),
    st.tuples(st.just("take"), st.integers(1, 5), st.booleans()),
    st.tuples(st.just("collect")),
)


@given(st.lists(_op, max_size=60))
def test_every_accepted_request_gets_exactly_one_verdict_with_its_number(ops):
    prefix = name()
    server = create_mailbox(prefix, capacity=4)
    client = MailboxClient.attach(MailboxNames.for_prefix(prefix))
    try:
        accepted, refused, taken, verdicts = [], 0, [], []

        def loop_takes(limit, ok):
            for req in server.take(limit):
                taken.append(req)
                assert server.answer(req.seq, ok, f"{req.kind} #{req.seq}")

        for op in ops:
            if op[0] == "submit":
                values = tuple(float(i) for i in range(op[2]))
                seq = client.submit(op[1], values)
                if seq is None:
                    refused += 1
                else:
                    accepted.append((seq, op[1], values))
            elif op[0] == "take":
                loop_takes(op[1], op[2])
            else:
                verdicts += client.collect()
        for _ in range(len(accepted) + 1):  # the loop catches up, then the service (bounded)
            if len(taken) >= len(accepted):
                break
            loop_takes(4, True)
            verdicts += client.collect()
        verdicts += client.collect()
        assert [(r.seq, r.kind, r.values) for r in taken] == accepted  # none lost, none twice, in order
        assert [v.seq for v in verdicts] == [a[0] for a in accepted]
        assert all(v.message == f"{a[1]} #{a[0]}" for v, a in zip(verdicts, accepted, strict=True))
        assert len(set(a[0] for a in accepted)) == len(accepted)
        assert client.requests.refused == refused and server.verdicts_unsent == 0
    finally:
        client.close()
        server.close()


def test_a_stop_gets_through_a_full_mailbox_once(mailbox):
    server, client = mailbox
    while client.submit("position") is not None:
        pass  # the request ring is full
    assert client.submit("position") is None
    assert not server.stop_requested()
    client.stop()
    assert server.stop_requested()
    assert not server.stop_requested()  # once per stop
    client.stop()
    client.stop()
    assert server.stop_requested() and not server.stop_requested()


def test_a_service_that_attaches_again_continues_the_stop_count_with_new_numbers(mailbox):
    server, client = mailbox
    client.stop()
    assert server.stop_requested()
    old_seq = client.submit("force_on", (2.0,))
    again = MailboxClient.attach(server.names)
    try:
        assert again.stops_sent == 1
        again.stop()
        assert server.stop_requested()
        new_seq = again.submit("force_off")
        assert new_seq is not None and old_seq is not None and new_seq != old_seq
        # the request the old service sent before the new one's stop is cancelled by it
        assert [r.seq for r in server.take()] == [new_seq]
        assert [(v.seq, v.ok, v.message) for v in again.collect()] == [
            (old_seq, False, "force_on: cancelled by a stop sent after it")
        ]
    finally:
        again.close()


def test_a_service_killed_while_asking_for_a_stop_is_replaced_and_stops_get_through(mailbox):
    server, client = mailbox
    client.stop()
    assert server.stop_requested()
    queued = client.submit("position")
    client._ctl[1] = client.requests.written  # died after the first store of its next stop
    assert not server.stop_requested()  # no count stored: no stop, and nothing unreadable
    again = MailboxClient.attach(server.names)
    try:
        assert again.stops_sent == 1
        again.stop()
        assert server.stop_requested() and server.stops_seen == 2
        assert server.take() == []  # what was submitted before the stop is cancelled
        (v,) = again.collect()
        assert v.seq == queued and v.message == "position: cancelled by a stop sent after it"
    finally:
        again.close()


def test_the_control_words_are_read_without_retries_whatever_the_status_lock_does(mailbox):
    """A writer preempted inside a sequence-locked write would make every read retry; the
    stop count is outside any lock: a stop is seen at once even while the block's sequence
    reads "being written"."""
    server, client = mailbox
    client.control._seq[0] += 1  # odd: as if a write of the block were under way forever
    client.stop()
    assert server.stop_requested()
    assert client.control.torn_retries == 0 and server.control.torn_retries == 0


def test_a_request_taken_after_its_deadline_is_refused_not_applied(mailbox):
    server, client = mailbox
    late = client.submit("position", timeout=0.0)
    ok = client.submit("force_off", timeout=60.0)
    time.sleep(0.001)
    assert [r.seq for r in server.take()] == [ok]
    (v,) = client.collect()
    assert v.seq == late and v.message == "position: expired before the loop could take it; not applied"
    assert server.expired == 1


def test_a_long_message_is_cut_at_a_character_boundary(mailbox):
    server, client = mailbox
    seq = client.submit("tref", (1.0, 1.0, 0.7))
    (req,) = server.take()
    assert req.values == (1.0, 1.0, 0.7)
    server.answer(seq, False, "é" * (MESSAGE_BYTES // 2 + 100))
    (v,) = client.collect()
    assert v.seq == seq and not v.ok
    assert v.message == "é" * (MESSAGE_BYTES // 2) and len(v.message.encode()) <= MESSAGE_BYTES


def test_bad_requests_are_refused_at_either_end(mailbox):
    server, client = mailbox
    with pytest.raises(ValueError, match="kind = 'stop'; accepted: position, joint"):
        client.submit("stop")
    with pytest.raises(ValueError, match="7 values; accepted: at most 6"):
        client.submit("joint", (0.0,) * 7)
    client.requests.push_packed(REQUEST, 99, 0, 0, 200, 0, *(0.0,) * 6)  # a record no client makes
    assert server.take() == []
    (v,) = client.collect()
    assert v.seq == 99 and not v.ok and "kind code 200" in v.message


def test_the_loop_never_blocks_when_the_service_stops_reading(mailbox):
    server, _ = mailbox
    for i in range(6):
        server.answer(i, True)
    assert server.verdicts_unsent == 2  # 4 slots; the rest counted, nothing waited


def test_the_loop_takes_no_request_it_has_no_room_to_answer(mailbox):
    server, client = mailbox
    seqs = [client.submit("position") for _ in range(4)]
    for req in server.take(limit=4):
        server.answer(req.seq, True)
    later = client.submit("force_on", (2.0,))
    assert server.take() == []  # four verdicts uncollected: no room, the request waits
    assert [v.seq for v in client.collect()] == seqs
    assert [r.seq for r in server.take()] == [later]


def test_a_service_can_tell_that_the_loop_made_its_segments_again():
    prefix = name()
    server = create_mailbox(prefix, capacity=4)
    client = MailboxClient.attach(MailboxNames.for_prefix(prefix))
    try:
        assert not client.stale()
        server.close()  # the loop's process ended: its segments are gone
        assert client.stale()
        server = create_mailbox(prefix, capacity=4)  # restarted under the same names
        assert client.stale()
        again = MailboxClient.attach(MailboxNames.for_prefix(prefix))
        assert not again.stale()
        again.close()
    finally:
        client.close()
        server.close()


def test_a_stop_cancels_what_was_submitted_before_it_and_nothing_after(mailbox):
    server, client = mailbox
    before = [client.submit("position"), client.submit("workspace", (0.3, 0.1, 0.0))]
    client.stop()
    after = client.submit("force_off")
    assert server.stop_requested()
    assert [r.seq for r in server.take()] == [after]
    assert [(v.seq, v.ok) for v in client.collect()] == [(before[0], False), (before[1], False)]
    assert server.cancelled == 2
