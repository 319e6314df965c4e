"""One dealer (es_ray.runtime.dealing) drives every dealing loop: the pool's own
(`workers.dispatch: direct`), a node dispatcher's and the scale model's. The same completion
sequence replayed through each gives the same sends, to the same workers, in the same order.
No Ray: the members are fakes, and the loops' `ray` is a stand-in that answers in the scripted
order."""

from types import SimpleNamespace

import numpy as np
import pytest

from es_ray.bench.simulation import Costs, simulate_detail, steady_in_flight
from es_ray.play.protocol import NodeBatch, Offspring, Score, TaskResult
from es_ray.runtime import node_dispatch, pool, transport
from es_ray.runtime.dealing import IN_FLIGHT_PER_WORKER, PREFETCH_BELOW, Pace, in_flight

pytestmark = pytest.mark.unit


class ScriptedRay:
    """`ray.wait` / `ray.get` of a loop, answering its tasks in a given order of (worker,
    offspring ids): the next one in the script is ready when the loop waits (and only it)."""

    def __init__(self, order):
        self.order, self.ready = list(order), []

    def wait(self, refs, num_returns=1, timeout=None):
        ready = [r for r in self.ready if r in refs]
        if not ready:
            w, ids = self.order.pop(0)
            ready = [r for r in refs if (r.member, r.ids) == (w, ids)]
            assert ready, f"the loop did not send offspring {ids} to worker {w} before it answered"
            self.ready.extend(ready)
        return ready[:1] if timeout is None or timeout else ready, []

    def get(self, ref):
        self.ready.remove(ref)
        scores = tuple(Score(i, -float(i), 1, 1) for i in ref.ids)
        return TaskResult(0, ref.member, scores, play_s=1.0)


class Ref:
    def __init__(self, member, ids):
        self.member, self.ids = member, ids


class FakeWorker:
    """A member whose `evaluate.remote(task)` records the send and gives a Ref."""

    def __init__(self, w, sent):
        self.evaluate = SimpleNamespace(remote=lambda task: self._send(w, task, sent))

    @staticmethod
    def _send(w, task, sent):
        ids = tuple(o.id for o in task.offspring)
        sent.append((w, ids))
        return Ref(w, ids)


class FixedPace(Pace):
    def __init__(self, depth):
        super().__init__()
        self.depth = depth

    def in_flight(self, chunk=1):
        return self.depth


def offspring(lam):
    return [Offspring(k, None, k) for k in range(lam)]


def pool_sends(workers, lam, depth, order, monkeypatch):
    sent = []
    p = pool.WorkerPool.__new__(pool.WorkerPool)  # the pool's state without its actors
    p.config = SimpleNamespace(workers=SimpleNamespace(timeout_s=None, stall_s=60.0, dispatch="direct"), env=None)
    p.members = [FakeWorker(w, sent) for w in range(workers)]
    p.available, p.pings, p.infos, p.theta = [True] * workers, {}, [], "driver"
    p.requests = p.worker_requests = p.deals = 0
    p.group_size = 1
    p.pace, p.say = FixedPace(depth), print
    monkeypatch.setattr(pool, "ray", ScriptedRay(order))
    monkeypatch.setattr(transport, "ray", pool.ray)
    scores = p.dispatch(0, None, offspring(lam), list(range(workers)), None)
    assert [s.id for s in scores] == list(range(lam))  # offspring order, whatever the arrival
    return sent


def dispatcher_sends(workers, lam, depth, order, monkeypatch):
    sent = []
    monkeypatch.setattr(node_dispatch, "ray", ScriptedRay(order))
    monkeypatch.setattr(transport, "ray", node_dispatch.ray)
    d = node_dispatch.NodeDispatcher(timeout_s=None)
    joined = tuple((w, FakeWorker(w, sent)) for w in range(workers))
    report = d.take(NodeBatch(0, None, tuple(offspring(lam)), joined=joined, in_flight=depth))
    assert sorted(s.id for s in report.scores) == list(range(lam)) and report.requests == len(sent)
    return sent


@pytest.mark.parametrize("workers,lam,depth", [(8, 16, 1), (8, 16, 2), (6, 61, 1), (6, 61, 2), (16, 200, 2)])
def test_the_pool_a_node_dispatcher_and_the_model_send_the_same_chunks_in_the_same_order(
    workers, lam, depth, monkeypatch
):
    durations = np.random.default_rng(lam + depth).lognormal(0.0, 1.0, lam)  # a long tail: order matters
    model = simulate_detail(durations, workers, workers, "direct", None, Costs(), in_flight=depth)
    assert model.in_flight == depth and len(model.answered) == len(model.sent)
    order = list(model.answered)  # the completion sequence of the model's generation
    assert pool_sends(workers, lam, depth, order, monkeypatch) == list(model.sent)
    assert dispatcher_sends(workers, lam, depth, order, monkeypatch) == list(model.sent)


def test_a_second_chunk_in_flight_only_where_the_round_trip_matters():
    assert in_flight(None, 0.001) == 1 and in_flight(0.5, None) == 1  # nothing seen yet: greedy
    assert in_flight(PREFETCH_BELOW * 0.001 * 0.99, 0.001) == IN_FLIGHT_PER_WORKER
    assert in_flight(PREFETCH_BELOW * 0.001 * 1.01, 0.001) == 1
    pace = Pace()
    for _ in range(30):
        pace.saw(2, 0.030, 0.004)  # chunks of two 15 ms episodes, 4 ms round trips
    assert pace.in_flight(1) == IN_FLIGHT_PER_WORKER and pace.play_s == pytest.approx(0.015)
    for _ in range(30):
        pace.saw(1, 0.9)  # Pong's episodes: a second a chunk
    assert pace.in_flight(1) == 1
    # the model decides as the pool would, once it has seen such episodes
    assert steady_in_flight(np.full(10, 0.033), Costs(latency_s=0.001, send_s=0.0005, receive_s=0.0005)) == 2
    assert steady_in_flight(np.full(10, 0.74), Costs(latency_s=0.001, send_s=0.0005, receive_s=0.0005)) == 1


def test_a_dispatcher_keeps_its_relay_and_a_group_made_again_hands_its_offspring_back():
    from collections import deque

    from es_ray.runtime.dealing import NodeDealer, keep_relays, relay_groups

    groups = {("a", 0): [0, 1], ("b", 0): [2, 3], ("c", 0): [4, 5], ("d", 0): [6, 7]}
    relays = relay_groups(groups, 2)
    assert relays == {("relay", "a", 0): [("a", 0), ("b", 0)], ("relay", "c", 0): [("c", 0), ("d", 0)]}
    # node a is gone and node c has a second group: b stays with its relay (consecutive groups
    # would have moved it), c's new group joins c's relay
    again = {("b", 0): [2, 3], ("c", 0): [4], ("c", 1): [5], ("d", 0): [6, 7]}
    assert keep_relays(relays, again) == {
        ("relay", "a", 0): [("b", 0)],
        ("relay", "c", 0): [("c", 0), ("c", 1), ("d", 0)],
    }
    dealer = NodeDealer(deque(range(8)), chunk_size=1, in_flight=1)
    first = {b.group: b.offspring for b in dealer.deal({"x": [0, 1], "y": [2, 3]})}
    assert first == {"x": (0, 1, 2, 3), "y": (4, 5, 6, 7)}
    dealer.answered("x", [0, 1])  # x answered, holding 2 and 3 still
    # x is not among the groups any more (made again): what it held comes back to be dealt
    assert [(b.group, b.offspring) for b in dealer.deal({"z": [0, 1]})] == [("z", (2, 3))]


def test_lockstep_groups_are_never_split_by_chunks_batches_or_what_comes_back():
    """A language model's lockstep batches (es_ray.play.language) are the offspring of one id //
    K: the dealer cuts chunks and node batches on those boundaries, also when a partial group
    (λ not a multiple of K) or a lost group's offspring come back to the front."""
    from collections import deque

    from es_ray.runtime.dealing import Dealer, NodeDealer, cut, group_of

    by4 = group_of(4)
    assert group_of(1) is None
    assert cut(list(range(10)), [3, 3, 3, 1]) == [(0, 1, 2), (3, 4, 5), (6, 7, 8), (9,)]
    assert cut(list(range(10)), [3, 3, 3, 1], by4) == [(0, 1, 2, 3), (4, 5, 6, 7), (8, 9)]
    assert cut([8, 9, 0, 1, 2, 3, 4], [2, 2, 2, 1], by4) == [(8, 9), (0, 1, 2, 3), (4,)]
    dealer = Dealer([0, 1, 2], group=by4)
    dealer.add(list(range(10)), 1)
    assert [s.chunk for s in dealer.deal()] == [(0, 1, 2, 3), (4, 5, 6, 7), (8, 9)]

    def groups_of(batches):
        return [{o // 4 for o in b.offspring} for b in batches]

    nodes = NodeDealer(deque(range(10)), chunk_size=1, in_flight=1, group=by4)
    first = nodes.deal({"x": [0], "y": [1], "z": [2]})  # batches of 2 a worker, ended on a group's end
    assert [b.offspring for b in first] == [(0, 1, 2, 3), (4, 5, 6, 7), (8, 9)]
    nodes.answered("x", [0, 1, 2, 3])
    nodes.lose("z")  # the partial group comes back to the front, then y's
    nodes.lose("y")
    assert list(nodes.pending) == [4, 5, 6, 7, 8, 9]
    again = nodes.deal({"x": [0]})
    assert [b.offspring for b in again] == [(4, 5, 6, 7)]  # 2 a worker, taken to the group's end
    nodes.answered("x", [4, 5, 6, 7])
    assert [b.offspring for b in nodes.deal({"x": [0]})] == [(8, 9)]
    assert all(len(g) == 1 for g in groups_of(first + again))
