"""How a generation's offspring are dealt: one dealer, as plain state machines (no Ray).

Everything that deals drives these objects and only sends what they answer: the pool's own
loop (es_ray.runtime.pool, `workers.dispatch: direct`), each node dispatcher's and relay's
(es_ray.runtime.node_dispatch) and the scale model's simulation (es_ray.bench.model).

- `Dealer` deals chunks of items to members (workers): it is told what to deal (`add`), that
  a member is there (`join`), answered (`done`) or was lost (`lose`), and answers which chunk
  goes to which member (`deal`). Dealing is greedy list scheduling: whichever member is free
  first takes the next chunk, in offspring order.
- `NodeDealer` deals batches of offspring to node groups (the driver's side of
  `workers.dispatch: per_node`, and with `relayed` both the driver's to its relays and each
  relay's to its dispatchers: `relay_groups`, `keep_relays`): told that a group answered
  (`answered`) or is gone (`lose`),
  it answers which batch goes to which group (`deal`). A batch fills two places a worker while
  much is left (so that a node asks the driver a few times a generation, not once an
  episode); the node's dispatcher deals it greedily to its own workers with its own `Dealer`.
- `Pace` decides how many chunks a member holds at once (`in_flight`). A second chunk queued
  on a worker hides the round trip between two chunks, but it is committed to that worker
  before anyone knows how long the first will play: with λ = 2W it deals the whole generation
  at the start and the generation lasts as long as its worst *pair* of episodes (late Pong:
  half the greedy rate). So a member holds a second chunk only where the round trip matters,
  when a chunk plays in under PREFETCH_BELOW round trips (the pool measures both as it deals),
  and only while more chunks are queued than there are members: the generation's last wave is
  dealt greedily, one chunk to whoever is free, so that no chunk of it waits behind another.

Which member plays an offspring never changes its score (a pure function of θ_t and its seed),
and the scores are indexed by offspring, never by arrival: θ does not depend on any of this.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from collections.abc import Callable, Hashable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field

from es_ray.play.protocol import lockstep_group

IN_FLIGHT_PER_WORKER = 2  # the most chunks a member holds at once (when `Pace` says a second pays)
PREFETCH_BELOW = 20  # a second chunk in flight while a chunk plays in under this many round trips
WORKERS_PER_DISPATCHER = 16  # a node dispatcher's workers at most (more on a node: more dispatchers)
SMOOTHING = 0.2  # weight of the newest sample in `Pace`'s running means


def chunk_sizes(n: int, members: int, chunk_size: int | None) -> list[int]:
    """How `n` offspring are cut into requests, in the order they are handed out: `chunk_size`
    each, or (None) in decreasing sizes after the "factoring" schedule (Hummel, Schonberg and
    Flynn 1992): `members` chunks at a time, each ⌈remaining / (4 · members)⌉. Large chunks
    while much is left cost few requests (each one costs its sender 1–2 ms of CPU); single
    offspring at the end let the members finish nearly together. The divisor is 4, not the
    paper's 2, so that a member may hold two chunks at once."""
    if chunk_size is not None:
        return [min(chunk_size, n - i) for i in range(0, n, chunk_size)]
    sizes, left = [], n
    while left:
        size = -(-left // (4 * members))
        for _ in range(members):
            take = min(size, left)
            if take:
                sizes.append(take)
                left -= take
    return sizes


def cut(items: Sequence, sizes: Iterable[int], group: Callable | None = None) -> list[tuple]:
    """`items` in consecutive chunks of `sizes`; with `group` (an item's lockstep group, see
    `group_of`), each chunk goes on to the end of its last item's group, so that none is split."""
    chunks: list[tuple] = []
    start = 0
    for size in sizes:
        if start >= len(items):
            break
        end = min(start + size, len(items))
        while group is not None and end < len(items) and group(items[end]) == group(items[end - 1]):
            end += 1
        chunks.append(tuple(items[start:end]))
        start = end
    return chunks


def group_of(group_size: int, ident: Callable = lambda item: item) -> Callable | None:
    """An item's lockstep group, id // `group_size`, where groups are dealt whole (a language
    model's lockstep batches: es_ray.play.language); None where any split will do."""
    return None if group_size <= 1 else (lambda item: lockstep_group(ident(item), group_size))


def batch_size(
    left: int, node_workers: int, total_workers: int, held: int, in_flight: int = IN_FLIGHT_PER_WORKER
) -> int:
    """Offspring in the next batch for a node of `node_workers` (of `total_workers`) that holds
    `held` unscored, out of `left`: enough to give each of its workers `in_flight` chunks, but
    no more than its share of `left` in proportion to its workers; or, if more, half that share
    (as factoring halves, so that the nodes finish together); at least one."""
    total = max(total_workers, 1)
    fill = min(node_workers * in_flight - held, math.ceil(left * node_workers / total))
    half_share = math.ceil(left * node_workers / (2 * total))
    return max(1, min(left, max(fill, half_share)))


def dispatch_groups(
    members: list[tuple[int, str]], previous: Mapping[int, tuple[str, int]] | None = None
) -> dict[tuple[str, int], list[int]]:
    """The node dispatchers' groups of (member, node id) pairs, keyed (node id, group on that
    node), at most WORKERS_PER_DISPATCHER members each: a dispatcher sends its workers' requests
    one after the other, so a node of 72 workers gets 5 of them. Groups are stable: a member
    stays in its group of `previous` (member -> key, the last grouping) while it is on the same
    node, and one that is new there (or back, its place taken) joins the node's first group with
    room, else a new one. Without `previous`, each node's members in index order. Ordered by
    their first member."""
    previous = previous or {}
    groups: dict[tuple[str, int], list[int]] = {}
    newcomers = []
    for w, node in sorted(members):
        key = previous.get(w)
        if key is not None and key[0] == node and len(groups.get(key, ())) < WORKERS_PER_DISPATCHER:
            groups.setdefault(key, []).append(w)
        else:
            newcomers.append((w, node))
    for w, node in newcomers:
        mine = sorted(k for k in groups if k[0] == node)
        key = next((k for k in mine if len(groups[k]) < WORKERS_PER_DISPATCHER), None)
        if key is None:
            taken = {k[1] for k in mine} | {k[1] for k in previous.values() if k[0] == node}
            key = (node, next(i for i in itertools.count() if i not in taken))
        groups.setdefault(key, []).append(w)
    return {k: sorted(ws) for k, ws in sorted(groups.items(), key=lambda kw: min(kw[1]))}


def relay_groups(groups: dict[tuple, list[int]], per_relay: int) -> dict[tuple, list[tuple]]:
    """Node dispatchers' groups (`dispatch_groups`) under relays, `per_relay` consecutive groups
    each, in their order: relay key ("relay", *its first group's key) -> its groups' keys (the
    relay runs on its first group's node)."""
    keys = list(groups)
    return {("relay", *keys[i]): keys[i : i + per_relay] for i in range(0, len(keys), per_relay)}


def keep_relays(relays: dict[tuple, list[tuple]], groups: dict[tuple, list[int]]) -> dict[tuple, list[tuple]]:
    """`relays` for the node dispatchers' groups made again (`groups`): each group that was
    there keeps its relay (a dispatcher answers only the relay that sent it its batch), a group
    that is gone leaves it, a new one joins a relay of its node or gets one of its own."""
    relay_of = {k: r for r, keys in relays.items() for k in keys}
    kept: dict[tuple, list[tuple]] = {}
    for key in groups:
        r = relay_of.get(key) or next((relay_of[k] for k in relay_of if k[0] == key[0]), ("relay", *key))
        relay_of[key] = r
        kept.setdefault(r, []).append(key)
    return kept


def in_flight(play_s: float | None, round_trip_s: float | None) -> int:
    """Chunks a member holds at once: IN_FLIGHT_PER_WORKER while a chunk plays in under
    PREFETCH_BELOW round trips (there a member that waited a round trip for each chunk would
    lose more than 1/PREFETCH_BELOW of its time), else one: greedy list scheduling. One while
    nothing has been seen yet."""
    if play_s is None or round_trip_s is None:
        return 1
    return IN_FLIGHT_PER_WORKER if play_s < PREFETCH_BELOW * round_trip_s else 1


@dataclass
class Pace:
    """Running means of what an offspring takes to play and what a round trip to a member
    costs (its answer's arrival less its send less its play, measured on chunks sent to a member
    that held nothing), from which `in_flight` follows; kept across generations."""

    play_s: float | None = None  # seconds an offspring plays
    round_trip_s: float | None = None  # seconds a chunk waits besides its play

    def saw(self, offspring: int, play_s: float, round_trip_s: float | None = None) -> None:
        if offspring > 0:
            self.play_s = _mean(self.play_s, play_s / offspring)
        if round_trip_s is not None:
            self.round_trip_s = _mean(self.round_trip_s, max(round_trip_s, 0.0))

    def in_flight(self, chunk: int = 1) -> int:
        """Chunks a member holds at once, for chunks of about `chunk` offspring."""
        play = None if self.play_s is None else self.play_s * max(chunk, 1)
        return in_flight(play, self.round_trip_s)


def _mean(old: float | None, new: float) -> float:
    return new if old is None else (1 - SMOOTHING) * old + SMOOTHING * new


@dataclass(frozen=True)
class Send:
    """Send `chunk` to `member`; `behind`: how many chunks it held already (0: it was idle)."""

    member: Hashable
    chunk: tuple
    behind: int


class Dealer:
    """Chunks of items to members, greedily: each member holds up to `in_flight` chunks, a
    member that answers takes the next chunk in order. Members are served in the order they
    joined (the pool's index order), breadth first: every free member gets a chunk before any
    its second, so that as few chunks as members (lockstep's) still go one to each. A second
    chunk is dealt only while more chunks than members are queued, or while more is to come
    (`last` False: a node dispatcher's batch with others after it): the generation's last wave
    goes greedily."""

    def __init__(self, members: Iterable[Hashable] = (), in_flight: int = 1, group: Callable | None = None):
        self.in_flight = in_flight
        self.group = group  # `group_of`: chunks are cut on group boundaries
        self.queue: deque[tuple] = deque()
        self.held: dict[Hashable, list[tuple]] = {m: [] for m in members}  # each member's chunks, oldest first
        self.last = True  # what is queued ends the generation

    def add(self, items: Sequence, chunk_size: int | None) -> None:
        """Deal `items` after what is queued, cut by `chunk_sizes` over the present members."""
        if items:
            self.queue.extend(cut(items, chunk_sizes(len(items), max(len(self.held), 1), chunk_size), self.group))

    def join(self, member: Hashable) -> None:
        self.held.setdefault(member, [])

    def leave(self, member: Hashable) -> list[tuple]:
        """`member` is no longer dealt to; the chunks it held (oldest first), not dealt again."""
        return self.held.pop(member, [])

    def requeue(self, chunks: Sequence[tuple]) -> None:
        """`chunks` back to the front of the queue, in their order."""
        self.queue.extendleft(reversed(chunks))

    def lose(self, member: Hashable) -> list[tuple]:
        """`member` is out: its chunks go back to the front of the queue (and are returned)."""
        chunks = self.leave(member)
        self.requeue(chunks)
        return chunks

    def done(self, member: Hashable, chunk: tuple) -> None:
        """`member` answered `chunk` (a member that left meanwhile: nothing to do)."""
        held = self.held.get(member)
        if held is not None and chunk in held:
            held.remove(chunk)

    def deal(self) -> list[Send]:
        sends = []
        for depth in range(self.in_flight):
            for member, held in self.held.items():
                # behind another chunk only what is not the last wave (committed before the
                # first one's length is known, a last-wave chunk would end the generation late)
                if (
                    self.queue
                    and len(held) <= depth
                    and (depth == 0 or not self.last or len(self.queue) > len(self.held))
                ):
                    chunk = self.queue.popleft()
                    sends.append(Send(member, chunk, len(held)))
                    held.append(chunk)
        return sends

    def load(self, member: Hashable) -> int:
        return len(self.held.get(member, ()))

    def hungry(self) -> bool:
        """Nothing queued while a member has a free place (a node dispatcher then asks for more)."""
        return not self.queue and any(len(h) < self.in_flight for h in self.held.values())

    def idle(self) -> bool:
        """Nothing queued, nothing held."""
        return not self.queue and not any(self.held.values())

    def pending_items(self) -> list:
        """Every item not answered yet: queued or held."""
        return [item for chunk in [*self.queue, *(c for held in self.held.values() for c in held)] for item in chunk]

    def take_queue(self) -> list:
        """Every queued item, in order, the queue emptied (no member left to play them)."""
        items = [item for chunk in self.queue for item in chunk]
        self.queue.clear()
        return items


@dataclass(frozen=True)
class Batch:
    """Send `offspring` to node group `group` (of `members`), to be cut in chunks of
    `chunk_size`, each worker to hold up to `in_flight`; `more`: whether anything is left once
    this round is dealt."""

    group: Hashable
    members: tuple
    offspring: tuple
    chunk_size: int
    more: bool
    in_flight: int


@dataclass
class NodeDealer:
    """A generation's offspring to node groups: a group gets a batch (`batch_size`, `slots`
    places a worker) whenever it has no call open, and answers with the scores since its last
    answer; a group that is gone hands its unscored offspring back to the front. Its workers
    hold `in_flight` chunks at once (the node's dispatcher deals them). `ident` names an item
    (its offspring id)."""

    pending: deque
    chunk_size: int | None = None
    in_flight: int = 1
    slots: int = IN_FLIGHT_PER_WORKER  # chunks a batch fills a worker's place with (batch_size's in_flight)
    upstream_more: bool = False  # a relay's: whether its own dealer has more to come
    ident: Callable = field(default=lambda item: item)
    group: Callable | None = None  # `group_of`: a batch goes on to the end of its last item's group
    held: dict = field(default_factory=dict)  # group -> {id: item} unscored
    busy: set = field(default_factory=set)  # groups with a call open

    def deal(self, groups: dict[Hashable, Sequence]) -> list[Batch]:
        for key in [k for k, held in self.held.items() if held and k not in groups and k not in self.busy]:
            self.lose(key)  # a group made again without this one (a member came or went): its offspring come back
        total, left = sum(map(len, groups.values())), len(self.pending)
        # chunks as the direct dealing would cut them now (factoring), whichever group takes them
        chunk = self.chunk_size if self.chunk_size is not None else max(1, -(-left // (4 * max(total, 1))))
        chosen = []
        for key, members in groups.items():
            # a group that holds offspring gets an empty batch only to hear that no more will come
            # (a relay with more to come upstream has nothing to tell it: it would answer at once)
            if key in self.busy or not (self.pending or (self.held.get(key) and not self.upstream_more)):
                continue
            n = batch_size(left, len(members), total, len(self.held.get(key, ())), self.slots) if self.pending else 0
            items = [self.pending.popleft() for _ in range(min(n, len(self.pending)))]
            while (
                self.group is not None
                and items
                and self.pending
                and self.group(self.pending[0]) == self.group(items[-1])
            ):
                items.append(self.pending.popleft())
            chosen.append((key, tuple(members), tuple(items)))
        batches = []
        for key, members, items in chosen:
            self.held.setdefault(key, {}).update((self.ident(o), o) for o in items)
            self.busy.add(key)
            batches.append(Batch(key, members, items, chunk, bool(self.pending) or self.upstream_more, self.in_flight))
        return batches

    def answered(self, group: Hashable, scored: Iterable, returned: Sequence = ()) -> None:
        """`group` answered: the ids it scored, the items it handed back (to the front)."""
        self.busy.discard(group)
        held = self.held.setdefault(group, {})
        for i in scored:
            held.pop(i, None)
        for o in returned:
            held.pop(self.ident(o), None)
        self.pending.extendleft(reversed(returned))

    def lose(self, group: Hashable) -> list:
        """`group` is gone (its dispatcher died): its unscored offspring, in offspring order, to the front."""
        self.busy.discard(group)
        back = sorted(self.held.pop(group, {}).values(), key=self.ident)
        self.pending.extendleft(reversed(back))
        return back

    def finished(self) -> bool:
        return not self.pending and not self.busy

    def should_answer(self, groups: Iterable[Hashable]) -> bool:
        """A relay's answer rule, as a node dispatcher's: with more to come upstream, once nothing
        is pending here while one of its `groups` waits for work; else once everything is scored."""
        if self.upstream_more:
            return not self.pending and any(g not in self.busy for g in groups)
        return self.finished()
