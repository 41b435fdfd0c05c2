"""Treelet restructuring of a small tree (Karras & Aila, "Fast Parallel Construction of
High-Quality Bounding Volume Hierarchies", HPG 2013), for Bonsai's top tree.

Bonsai's top tree has a few hundred to a few thousand leaves (the promoted mini-tree nodes), each
standing for a whole subtree whose cost does not depend on how the top tree is shaped; the top
tree's share of the SAH is the sum of its inner nodes' areas (times ``C_t``). For every inner node,
in post-order, a *treelet* is formed as Karras & Aila do: start from the node's two children and
repeatedly open the treelet leaf of largest area that is an inner node, up to ``size`` treelet
leaves (7 by default). The binary tree over those treelet leaves that minimises the sum of the
areas of its inner nodes is found exactly, by dynamic programming over the subsets of the leaves
(``3^size`` steps), and replaces the treelet when it is cheaper. A treelet leaf keeps its subtree,
so boxes of the nodes above stay the same. ``passes`` repetitions over the tree; the result is
laid out again with siblings adjacent (``layouts/binary.py``).

A pass after the first searches again only the treelets that a replacement has touched since they
were last searched and kept (``memo``, exact: the same trees as searching them all). On the top
trees of Sibenik, Crytek Sponza and Conference (about 640 inner nodes each, 4 passes), 1569-1696
searches became 629-702, and the restructuring took 0.40-0.46 of its time (3.6 -> 1.6 ms on
Sibenik). Within a pass the small subtrees are searched in parallel before the nodes above them
(the same trees as the serial post-order): 1.47 -> 0.99 ms on Sibenik's top tree at 2 threads,
2.76 -> 1.84 ms on Crytek Sponza's, unchanged at 1 thread.

Deterministic: a fixed visiting order and first-of-equals choices.
"""

from __future__ import annotations

import numpy as np

from ..kernels.aabb import half_area
from numba import prange

from ..kernels.jit import kernel, parallel_kernel
from ..kernels.tasks import new_counter, next_task, workers

INF32 = np.float32(np.inf)

MIN_GAIN = 1e-3
"""A treelet is replaced only when that lowers its inner nodes' area by this fraction: on 10^5
triangles about one centroid every box is nearly the same, and replacing treelets for gains of
1e-5 turned the top tree into chains (depth 19 -> 36) for an SAH 0.001 % lower."""


@kernel
def _area(lo, hi, i):
    return half_area(lo[i, 0], lo[i, 1], lo[i, 2], hi[i, 0], hi[i, 1], hi[i, 2])


@kernel
def _post_order(left, right, is_leaf, root):
    n = left.shape[0]
    out = np.empty(n, np.int64)
    stack = np.empty(n + 1, np.int64)
    state = np.zeros(n, np.uint8)
    k = 0
    sp = 0
    stack[0] = root
    sp = 1
    while sp > 0:
        x = stack[sp - 1]
        if is_leaf[x] or state[x] == 1:
            sp -= 1
            if not is_leaf[x]:
                out[k] = x
                k += 1
            continue
        state[x] = 1
        stack[sp] = right[x]
        stack[sp + 1] = left[x]
        sp += 2
    return out[:k]


@kernel
def _emit(S, best_split, leaves, slots, ns, lo, hi, left, right, sub_lo, sub_hi):
    """Write the optimal tree over subset ``S`` into the free ``slots``; returns its node index
    and the number of slots used so far (iterative: an explicit stack of (subset, slot))."""
    # count bits
    m = 0
    x = S
    while x:
        m += x & 1
        x >>= 1
    if m == 1:
        j = 0
        while not (S >> j) & 1:
            j += 1
        return leaves[j], ns
    root_slot = slots[ns]
    ns += 1
    stack_s = np.empty(16, np.int64)
    stack_n = np.empty(16, np.int64)
    stack_s[0] = S
    stack_n[0] = root_slot
    sp = 1
    while sp > 0:
        sp -= 1
        s = stack_s[sp]
        node = stack_n[sp]
        for c in range(3):
            lo[node, c] = sub_lo[s, c]
            hi[node, c] = sub_hi[s, c]
        p = best_split[s]
        for side in range(2):
            t = p if side == 0 else s & ~p
            cnt = 0
            x = t
            while x:
                cnt += x & 1
                x >>= 1
            if cnt == 1:
                j = 0
                while not (t >> j) & 1:
                    j += 1
                child = leaves[j]
            else:
                child = slots[ns]
                ns += 1
                stack_s[sp] = t
                stack_n[sp] = child
                sp += 1
            if side == 0:
                left[node] = child
            else:
                right[node] = child
    return root_slot, ns


@kernel
def _search_nodes(lo, hi, left, right, is_leaf, nodes, times, size, memo, changed, unchanged):
    """Form and search the treelet of each node of ``nodes`` in turn, replacing it where that pays
    (``times``: the nodes' places in the passes, for ``memo``); returns ``(replaced, searched)``."""
    n_sub = 1 << size
    sub_lo = np.empty((n_sub, 3), np.float32)
    sub_hi = np.empty((n_sub, 3), np.float32)
    cost = np.empty(n_sub, np.float64)
    best_split = np.zeros(n_sub, np.int64)
    leaves = np.empty(size, np.int64)
    inner = np.empty(size, np.int64)
    replaced = 0
    searched = 0
    for k in range(nodes.shape[0]):
        x = nodes[k]
        # form the treelet: open the largest inner treelet leaf until `size` leaves
        m = 2
        leaves[0] = left[x]
        leaves[1] = right[x]
        ni = 1
        inner[0] = x
        while m < size:
            best = -1
            best_a = -1.0
            for j in range(m):
                if not is_leaf[leaves[j]]:
                    a = _area(lo, hi, leaves[j])
                    if a > best_a:
                        best_a = a
                        best = j
            if best < 0:
                break
            y = leaves[best]
            inner[ni] = y
            ni += 1
            leaves[best] = left[y]
            leaves[m] = right[y]
            m += 1
        if m < 3:
            continue
        if memo and unchanged[x] >= 0:
            latest = -1
            for j in range(ni):
                latest = max(latest, changed[inner[j]])
            if latest < unchanged[x]:
                continue
        now = times[k]
        searched += 1
        old_cost = 0.0
        for j in range(ni):
            old_cost += _area(lo, hi, inner[j])
        full = (1 << m) - 1
        # subset boxes and costs, by increasing subset
        for S in range(1, full + 1):
            low = S & -S
            if S == low:
                j = 0
                while not (S >> j) & 1:
                    j += 1
                for c in range(3):
                    sub_lo[S, c] = lo[leaves[j], c]
                    sub_hi[S, c] = hi[leaves[j], c]
                cost[S] = 0.0
                continue
            r = S & ~low
            j = 0
            while not (low >> j) & 1:
                j += 1
            for c in range(3):
                sub_lo[S, c] = min(sub_lo[r, c], lo[leaves[j], c])
                sub_hi[S, c] = max(sub_hi[r, c], hi[leaves[j], c])
            # best partition: P holds the lowest bit, P != S
            bestc = np.inf
            bp = low
            rest = S & ~low
            sub = rest
            while True:  # enumerate subsets `sub` of rest; P = low | sub, P != S
                P = low | sub
                if P != S:
                    c2 = cost[P] + cost[S & ~P]
                    if c2 < bestc:
                        bestc = c2
                        bp = P
                if sub == 0:
                    break
                sub = (sub - 1) & rest
            cost[S] = bestc + half_area(sub_lo[S, 0], sub_lo[S, 1], sub_lo[S, 2], sub_hi[S, 0], sub_hi[S, 1],
                                        sub_hi[S, 2])
            best_split[S] = bp
        if cost[full] < old_cost * (1.0 - MIN_GAIN):
            # rebuild: x stays the treelet's root, the other inner slots are reused
            slots = inner[:ni]  # slots[0] == x
            node, used = _emit(full, best_split, leaves, slots, 0, lo, hi, left, right, sub_lo, sub_hi)
            replaced += 1
            for j in range(ni):
                changed[slots[j]] = now
        else:
            unchanged[x] = now
    return replaced, searched


@kernel
def _chunks(order, left, right, is_leaf, root, most):
    """A pass's work in independent pieces: the subtrees of at most ``most`` inner nodes hanging
    below the others, as ranges ``[b, e)`` of the post-order ``order`` of the inner nodes (a
    subtree's inner nodes are contiguous there, ending with its root; largest first), and the
    places in ``order`` of the inner nodes above them (ascending). A treelet holds only nodes of
    its root's subtree, so the subtrees can be searched in any order, and the nodes above them
    after them, with the results of the plain post-order."""
    n = left.shape[0]
    m = order.shape[0]
    pos = np.full(n, -1, np.int64)
    size = np.zeros(n, np.int64)  # inner nodes of the subtree (0 for a leaf)
    for k in range(m):
        x = order[k]
        pos[x] = k
        size[x] = 1 + size[left[x]] + size[right[x]]
    chunks = np.empty((m, 2), np.int64)
    top = np.empty(m, np.int64)
    nc = 0
    nt = 0
    stack = np.empty(m + 1, np.int64)
    stack[0] = root
    sp = 1
    while sp > 0:
        sp -= 1
        x = stack[sp]
        if size[x] <= most:
            chunks[nc, 0] = pos[x] - size[x] + 1
            chunks[nc, 1] = pos[x] + 1
            nc += 1
            continue
        top[nt] = pos[x]
        nt += 1
        if not is_leaf[left[x]]:
            stack[sp] = left[x]
            sp += 1
        if not is_leaf[right[x]]:
            stack[sp] = right[x]
            sp += 1
    chunks = chunks[:nc]
    by_size = np.argsort(chunks[:, 0] - chunks[:, 1], kind="mergesort")
    return chunks[by_size].copy(), np.sort(top[:nt])


@parallel_kernel
def _search_pass(lo, hi, left, right, is_leaf, order, chunks, top, t0, size, memo, changed, unchanged, counts):
    """One pass: the chunks' subtrees in parallel (one task each), then the nodes above them in
    post-order; the treelets replaced and searched per chunk go to ``counts`` (its last row: the
    nodes above)."""
    n_c = chunks.shape[0]
    counter = new_counter()
    for _w in prange(workers(n_c)):
        while True:
            k = next_task(counter, n_c)
            if k < 0:
                break
            b = chunks[k, 0]
            e = chunks[k, 1]
            r, s = _search_nodes(lo, hi, left, right, is_leaf, order[b:e], t0 + np.arange(b, e), size, memo,
                                 changed, unchanged)
            counts[k, 0] = r
            counts[k, 1] = s
    r, s = _search_nodes(lo, hi, left, right, is_leaf, order[top], t0 + top, size, memo, changed, unchanged)
    counts[n_c, 0] = r
    counts[n_c, 1] = s


def restructure(lo, hi, left, right, is_leaf, root, size, passes, memo, most=None):
    """Treelet optimisation of the tree ``left, right`` (node boxes ``lo, hi``, modified in place);
    returns ``(treelets replaced, treelet searches run)``.

    Each pass visits the inner nodes in post-order. The subtrees of at most ``most`` inner nodes
    (default: a sixteenth of them, at least 16) are searched in parallel first (:func:`_chunks`),
    with the trees of the serial post-order whatever the threads; ``most=0`` searches every node
    in post-order on one thread.

    ``memo``: skip the search of a treelet that was searched before without being replaced when none
    of its inner nodes has changed since (the same treelet again, with the same boxes: the search
    would find the same answer). A node changes only as an inner node of a replaced treelet (its
    children and box are rewritten), and that treelet's root changes with it. So if a node that
    forms ``x``'s treelet changed, so did an inner node of that treelet: the root of the replaced
    treelet is the node itself or one of its ancestors, all of which down from ``x`` are inner
    nodes of ``x``'s treelet, or it is an ancestor of ``x``, and then ``x`` is one of its inner
    nodes or ``x``'s subtree stayed whole. Checking the leaves too was measured to change nothing
    (a mutant that left them out survived the test against ``memo=False``). The times are the
    nodes' places in the passes' post-orders, which order every two events that touch one
    treelet as the serial pass does. The trees are the same as without ``memo``.
    """
    n = left.shape[0]
    changed = np.full(n, -1, np.int64)  # when each node last changed
    unchanged = np.full(n, -1, np.int64)  # when each node's treelet was last searched and kept
    replaced = searched = 0
    for p in range(int(passes)):
        order = _post_order(left, right, is_leaf, root)
        cap = max(16, order.shape[0] // 16) if most is None else int(most)
        chunks, top = _chunks(order, left, right, is_leaf, root, cap)
        counts = np.zeros((chunks.shape[0] + 1, 2), np.int64)
        _search_pass(lo, hi, left, right, is_leaf, order, chunks, top, np.int64(p * (n + 1)), int(size), bool(memo),
                     changed, unchanged, counts)
        replaced += int(counts[:, 0].sum())
        searched += int(counts[:, 1].sum())
    return replaced, searched


@kernel
def relayout(lo, hi, left, right, is_leaf, leaf_first, root):
    """The tree as binary nodes with siblings adjacent (root 0): ``(lower, upper, first, count)``;
    a leaf keeps ``leaf_first`` and gets count 1."""
    n = left.shape[0]
    m = 0
    # count reachable nodes
    stack = np.empty(n + 1, np.int64)
    stack[0] = root
    sp = 1
    while sp > 0:
        sp -= 1
        x = stack[sp]
        m += 1
        if not is_leaf[x]:
            stack[sp] = left[x]
            stack[sp + 1] = right[x]
            sp += 2
    lower = np.empty((m, 3), np.float32)
    upper = np.empty((m, 3), np.float32)
    first = np.empty(m, np.int32)
    count = np.empty(m, np.int32)
    src = np.empty(m, np.int64)
    src[0] = root
    k = 1
    for i in range(m):  # breadth first: children of node i at k, k + 1
        x = src[i]
        for c in range(3):
            lower[i, c] = lo[x, c]
            upper[i, c] = hi[x, c]
        if is_leaf[x]:
            first[i] = leaf_first[x]
            count[i] = 1
        else:
            first[i] = k
            count[i] = 0
            src[k] = left[x]
            src[k + 1] = right[x]
            k += 2
    return lower, upper, first, count


def optimize(nodes, size: int = 7, passes: int = 2, memo: bool = True, most: int | None = None):
    """Treelet-optimise binary ``nodes`` (``(lower, upper, first, count)``, root 0, leaves of one
    reference each); returns new nodes of the same form, the number of treelets replaced and the
    number of treelet searches run. ``memo=False`` searches every treelet of every pass (the
    reference of the skip in :func:`restructure`; the same trees); ``most``: see
    :func:`restructure`."""
    lower, upper, first, count = nodes
    n = count.shape[0]
    if n < 5:
        return nodes, 0, 0
    lo = lower.copy()
    hi = upper.copy()
    is_leaf = count > 0
    left = np.where(is_leaf, -1, first).astype(np.int64)
    right = np.where(is_leaf, -1, first + 1).astype(np.int64)
    replaced, searched = restructure(lo, hi, left, right, is_leaf, 0, int(size), int(passes), bool(memo), most)
    return relayout(lo, hi, left, right, is_leaf, first.astype(np.int32), 0), int(replaced), int(searched)
