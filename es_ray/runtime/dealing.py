"""How a generation's offspring are cut into requests and dealt, as plain functions (no Ray):
the pool (es_ray.runtime.pool), the node dispatchers (es_ray.runtime.node_dispatch) and the
scale model (es_ray.bench.model) all deal by these."""

from __future__ import annotations

import math

IN_FLIGHT_PER_WORKER = 2  # a second queued chunk hides the round trip between chunks
WORKERS_PER_DISPATCHER = 16  # a node dispatcher's workers at most (more on a node: more dispatchers)


def chunk_sizes(n: int, members: int, chunk_size: int | None) -> list[int]:
    """How `n` offspring are cut into requests, in the order they are handed out: `chunk_size`
    each, or (None) in decreasing sizes after the "factoring" schedule (Hummel, Schonberg and
    Flynn 1992): `members` chunks at a time, each ⌈remaining / (4 · members)⌉. Large chunks
    while much is left cost few requests (each one costs its sender 1–2 ms of CPU); single
    offspring at the end let the members finish nearly together. The divisor is 4, not the
    paper's 2, because each member holds two chunks at once."""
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


def batch_size(left: int, node_workers: int, total_workers: int, held: int) -> int:
    """Offspring in the next batch for a node of `node_workers` (of `total_workers`) that holds
    `held` unscored, out of `left`: enough to give each of its workers IN_FLIGHT_PER_WORKER
    chunks, but no more than its share of `left` in proportion to its workers; or, if more, half
    that share (as factoring halves, so that the nodes finish together); at least one."""
    total = max(total_workers, 1)
    fill = min(node_workers * IN_FLIGHT_PER_WORKER - held, math.ceil(left * node_workers / total))
    half_share = math.ceil(left * node_workers / (2 * total))
    return max(1, min(left, max(fill, half_share)))


def hungry(queued: int, loads: list[int]) -> bool:
    """Whether a node dispatcher asks the driver for more: nothing queued, a worker with a free slot."""
    return queued == 0 and any(n < IN_FLIGHT_PER_WORKER for n in loads)


def dispatch_groups(members: list[tuple[int, str]]) -> dict[tuple[str, int], list[int]]:
    """The node dispatchers' groups of (member, node id) pairs: each node's members in index
    order, WORKERS_PER_DISPATCHER at a time, keyed (node id, group on that node). A dispatcher
    sends its workers' requests one after the other, so a node of 72 workers gets 5 of them."""
    groups: dict[tuple[str, int], list[int]] = {}
    on_node: dict[str, int] = {}
    for w, node in sorted(members):
        rank = on_node[node] = on_node.get(node, -1) + 1
        groups.setdefault((node, rank // WORKERS_PER_DISPATCHER), []).append(w)
    return groups
