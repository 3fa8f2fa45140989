from shared.credits import CreditGiver, CreditLedger
from shared.messages import Credit


def credit(consumer, free, received=0, stream="s1", done=()):
    return Credit(camera_id="c", consumer=consumer, free=free, stream=stream, received=received, done=list(done))


def test_capacity_counts_frames_on_the_wire():
    ledger = CreditLedger("s1")
    ledger.on_credit(credit("a", 2), now=0)
    assert ledger.pick() == "a"
    ledger.assign("a", 0, now=0)
    ledger.assign("a", 1, now=0)
    assert ledger.pick() is None  # two in flight, window 2
    ledger.on_credit(credit("a", 2), now=0.1)  # a stale repeat changes nothing
    assert ledger.pick() is None
    ledger.on_credit(credit("a", 1, received=2, done=[0]), now=0.2)
    assert ledger.pick() == "a" and ledger.in_flight() == 1


def test_credit_about_another_stream_counts_nothing_received():
    ledger = CreditLedger("s2")
    ledger.on_credit(credit("a", 2, received=50, stream="old"), now=0)
    ledger.assign("a", 0, now=0)
    assert ledger.consumers["a"].capacity() == 1


def test_work_is_spread_and_dead_consumers_give_back_their_frames():
    ledger = CreditLedger("s1", timeout_s=1.0)
    ledger.on_credit(credit("a", 2), now=0)
    ledger.on_credit(credit("b", 2), now=0)
    owners = []
    for seq in range(4):
        name = ledger.pick()
        ledger.assign(name, seq, now=seq)
        owners.append(name)
    assert sorted(owners) == ["a", "a", "b", "b"]
    lost = ledger.drop("a")
    assert lost == [seq for seq, o in enumerate(owners) if o == "a"]
    ledger.on_credit(credit("b", 2, received=2), now=0.5)
    assert ledger.expire(now=0.9) == []
    assert ledger.expire(now=2.0) == sorted(seq for seq, o in enumerate(owners) if o == "b")
    assert ledger.consumers == {} and ledger.in_flight() == 0


def test_giver_reports_state():
    giver = CreditGiver("c", "d", window=2)
    assert giver.credit().free == 2 and giver.credit().received == 0
    giver.on_frame("s1")
    giver.on_frame("s1")
    assert giver.credit().free == 0
    giver.on_done(0)
    c = giver.credit()
    assert (c.free, c.received, c.stream, c.done) == (1, 2, "s1", [0])
    giver.on_frame("s2")  # camera restarted: counting starts again
    assert giver.credit().received == 1


def ack(applied, held=None, retired=0, run="t1"):
    from shared.messages import Ack

    return Ack(camera_id="c", stream="s1", tracker_run=run, retired_below=retired, applied_below=applied, held=held)


def detected_ledger(seqs):
    ledger = CreditLedger("s1", redetect_after_s=2.0)
    ledger.on_credit(credit("a", 16), now=0)
    for i, seq in enumerate(seqs):
        ledger.assign("a", seq, now=0)
        ledger.on_credit(credit("a", 16, received=i + 1, done=[seq]), now=0)
    return ledger


def test_detections_that_went_nowhere_are_detected_again():
    """A camera and a tracker killed together: the new camera's frames were detected while no
    tracker listened. Its fresh ledger sees no tracker run change, but the Acks never list those
    seqs as held: after redetect_after_s they are sent again."""
    ledger = detected_ledger([5, 6, 7, 8])
    assert ledger.on_ack(ack(5, held=[7]), now=1.0) == ([], [])  # 5, 6, 8 missing since 1.0
    assert ledger.on_ack(ack(5, held=[6, 7]), now=2.5) == ([], [])  # 6 arrived after all
    retired, redo = ledger.on_ack(ack(5, held=[6, 7]), now=3.1)
    assert redo == [5, 8] and ledger.stats.redetect == 2
    assert ledger.needs_sending(5) and not ledger.needs_sending(6)


def test_detections_on_their_way_are_not_detected_again():
    ledger = detected_ledger([5, 6])
    ledger.on_ack(ack(5, held=[]), now=1.0)  # both still on their way to the tracker
    assert ledger.on_ack(ack(7, held=[]), now=1.3) == ([], [])  # applied: nothing missing
    assert ledger.on_ack(ack(7, held=[]), now=9.0) == ([], [])
    assert not ledger.missing_since


def test_an_ack_that_does_not_report_what_it_holds_changes_nothing():
    ledger = detected_ledger([5, 6])
    for now in (1.0, 5.0, 9.0):
        assert ledger.on_ack(ack(5, held=None), now=now) == ([], [])
