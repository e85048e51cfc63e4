//! Edmonds' weighted blossom algorithm (the primal-dual method with the bookkeeping of
//! Galil's survey and Van Rantwijk's well-known formulation): alternating-tree search from
//! every free vertex, blossom shrinking and expansion, and dual adjustments (δ₁ free-vertex
//! duals, δ₂ S–free edges, δ₃ S–S edges, δ₄ T-blossom duals).
//!
//! Two modes (`Mode`): `Restart`, the textbook O(n·(n + m)) stage structure with a full scan
//! per dual step, is the reference; `Heap` keeps trees across augmentations and makes every
//! dual step the next event of a priority queue over lazily updated duals (a vertex's dual is
//! stored as of the last time its top-level blossom's label changed, plus the label's rate
//! times the elapsed dual time), the O(n·m·log n) variant.
//!
//! Conventions: edge `k` has endpoints `2k` and `2k + 1`; `endpoint[p]` is a vertex and `p ^ 1`
//! the other end of the same edge. Vertices are `0..n`, blossoms `n..2n`. Duals are in doubled
//! units: `slack(k) = dual[i] + dual[j] − 2·w(k)` for edges between different top-level blossoms.
//! With integer weights every quantity stays an integer.

const NONE: i64 = -1;

/// An edge `(u, v, weight)`.
pub(super) type Edge = (u32, u32, i64);

/// A solved component: each vertex's partner, the vertex duals, and the blossoms with positive
/// dual as (vertices, dual).
#[derive(Debug)]
pub(super) struct Solution {
    pub mate: Vec<Option<u32>>,
    pub dual: Vec<i64>,
    pub blossoms: Vec<(Vec<u32>, i64)>,
}

/// How the search proceeds after an augmentation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Mode {
    /// The textbook stage structure: every augmentation ends the stage and all labels are
    /// rebuilt from scratch. O(n·(n + m)) at least; kept as the reference.
    Restart,
    /// The priority-queue variant. Only the two trees the augmenting path went through are
    /// dissolved (`dissolve`); every other tree keeps its labels and the search goes on with the
    /// same duals. The opening, while all trees are single free vertices, runs on an event heap
    /// (`greedy_opening`); after it, duals are lazy and every dual adjustment is the next event
    /// of one heap (`heap_step`): O(log m) instead of a scan of the labelled vertices.
    Heap,
}

/// See [`Solver::node`]. `dual`: the vertex or blossom dual as of `stamp` (see `now`);
/// `label`: 0 free, 1 S, 2 T, bit 4 marks blossoms during `scan_blossom`; `labelend`: the
/// endpoint through which the label was reached; `inblossom`: a vertex's top-level blossom.
/// `blossomparent`: the enclosing blossom, NONE at top level; `tree_root`: the root vertex of
/// the tree of a labelled top-level blossom; `tree_slot` (roots only): the slot of the tree's
/// member list, or [`NO_TREE`] / [`SINGLETON`]. `labelend` and `blossomparent` are stored in
/// 32 bits ([`narrow`]).
#[derive(Clone, Copy, Debug)]
struct Node {
    dual: i64,
    stamp: i64,
    labelend: i32,
    blossomparent: i32,
    inblossom: u32,
    tree_root: u32,
    tree_slot: u32,
    label: u8,
}

/// `tree_slot` of a root without a tree.
const NO_TREE: u32 = u32::MAX;
/// `tree_slot` of a root whose tree is its top-level blossom alone (see `join_tree`).
const SINGLETON: u32 = u32::MAX - 1;

/// The largest vertex or edge count one solve accepts: endpoints (`2m`) and blossoms (`2n`)
/// must fit the 32-bit fields of [`Node`]. [`Graph::new`](super::Graph::new) checks it.
pub(super) const MAX_SIZE: usize = 1 << 30;

/// An endpoint, blossom or NONE stored in a 32-bit [`Node`] field (in range by [`MAX_SIZE`]).
impl Node {
    /// A node before its first use.
    const UNUSED: Node = Node { dual: 0, stamp: 0, labelend: -1, blossomparent: -1, inblossom: 0, tree_root: u32::MAX, tree_slot: u32::MAX, label: 0 };
}

fn narrow(x: i64) -> i32 {
    debug_assert!((-1..2 * MAX_SIZE as i64).contains(&x));
    x as i32
}

/// An edge as the solver keeps it: endpoints `2k` and `2k + 1` are `ends[0]` and `ends[1]`;
/// `queued`: the key of the edge's one live event (Heap mode), `i64::MAX` without one;
/// `allowed`: known to be tight. One record per edge, so an event touches one cache line.
#[derive(Clone, Copy, Debug)]
struct EdgeRec {
    ends: [u32; 2],
    weight: i64,
    queued: i64,
    allowed: bool,
}

struct Solver {
    n: usize,
    edge: Vec<EdgeRec>,
    /// For each vertex, the remote endpoints of its edges.
    neighbend: Vec<u32>,
    /// `neighbend[nb_start[v]..nb_start[v + 1]]` are the remote endpoints of `v`'s edges, in
    /// edge order (one flat array: no allocation per vertex).
    nb_start: Vec<u32>,
    /// `mate[v]`: the remote endpoint of v's matched edge, or NONE.
    mate: Vec<i64>,
    /// The per-vertex and per-blossom state the search reads together (`0..n` vertices,
    /// `n..2n` blossoms), one 32-byte record each so that a vertex's dual, label and blossom
    /// come in one cache line.
    node: Vec<Node>,
    /// Children of blossom `b` at `b − n` (grown as blossoms are first used: most graphs need
    /// few, so nothing is allocated per possible blossom).
    blossomchilds: Vec<Vec<u32>>,
    blossombase: Vec<i64>,
    blossomendps: Vec<Vec<u32>>,
    bestedge: Vec<i64>,
    blossombestedges: Vec<Option<Vec<u32>>>,
    unusedblossoms: Vec<u32>,
    queue: Vec<u32>,
    /// Heap mode: single edges `(S-vertex, remote endpoint)` to examine, made tight by events.
    edge_queue: Vec<(u32, u32)>,
    /// Scratch for `add_blossom`: best edge to each neighbouring S-blossom, and which were set.
    bestedgeto: Vec<i64>,
    touched: Vec<u32>,
    mode: Mode,
    /// Top-level blossoms labelled in each tree: `tree_lists[node[root].tree_slot]` (a slot is
    /// taken when a tree starts and returned when it dissolves); may hold stale entries.
    tree_lists: Vec<Vec<u32>>,
    free_lists: Vec<u32>,
    /// Scratch for `dissolve`: the member list of a [`SINGLETON`] tree.
    singleton: Vec<u32>,
    /// Scratch for `scan_blossom`: the blossoms marked on the way up.
    path: Vec<usize>,
    scratch: Vec<u32>,
    /// Scratch for `dissolve`: the vertices of the trees it dissolves.
    region: Vec<u32>,
    /// Lazy duals (all modes; only `Heap` advances `now`). The search has changed duals by
    /// `now` in total; a top-level blossom's stored vertex and blossom duals are exact as of
    /// `stamp[b]`, and change since at the rate of its label (S: vertices −1, blossom +1;
    /// T: the opposite; unlabelled: 0).
    now: i64,
    /// Heap mode: `(time, kind, edge or blossom)` events — 2: an S–free edge becomes tight,
    /// 3: an S–S edge becomes tight, 4: a T-blossom's dual reaches zero. Entries may be stale
    /// or early; they are checked when they reach the top.
    events: RadixQueue,
    /// Heap mode: the time at which the free vertices' dual (the smallest) reaches zero.
    deadline: i64,
    /// Heap mode: the key of the one live heap entry of each blossom (at `b − n`, grown with
    /// the blossoms; edges keep theirs in [`EdgeRec`]), `i64::MAX` without one. A later push
    /// with a smaller key supersedes it.
    bqueued: Vec<i64>,
    /// Heap mode: the edges in the order of `greedy_opening` (made in `new`, taken by it).
    opening: Option<OpeningOrder>,
}

/// A monotone priority queue (a radix heap, Ahuja, Mehlhorn, Orlin and Tarjan 1990) of
/// `(time, kind, id)` events. Times popped never decrease and every pushed time is at least the
/// last popped (or peeked) one — true of the blossom algorithm's event times — so entries can
/// be bucketed by the highest bit in which they differ from the last minimum: O(1) pushes,
/// O(log range) amortised pops, no sift-down through a large binary heap. Ties pop in reverse
/// push order, deterministically.
#[derive(Debug)]
struct RadixQueue {
    last: u64,
    buckets: Vec<Vec<(u64, u32, u8)>>,
    len: usize,
}

impl Default for RadixQueue {
    fn default() -> Self {
        Self { last: 0, buckets: vec![Vec::new(); 65], len: 0 }
    }
}

impl RadixQueue {
    fn bucket(last: u64, key: u64) -> usize {
        if key == last { 0 } else { 64 - (key ^ last).leading_zeros() as usize }
    }

    fn push(&mut self, time: i64, kind: u8, id: u32) {
        let key = time as u64;
        debug_assert!(time >= 0 && key >= self.last, "a radix queue key below the last minimum");
        self.buckets[Self::bucket(self.last, key)].push((key, id, kind));
        self.len += 1;
    }

    /// The smallest time, moving the entries with it into bucket 0.
    fn min_key(&mut self) -> Option<i64> {
        if self.len == 0 {
            return None;
        }
        if self.buckets[0].is_empty() {
            let i = (1..65).find(|&i| !self.buckets[i].is_empty()).expect("a non-empty bucket");
            let items = std::mem::take(&mut self.buckets[i]);
            self.last = items.iter().map(|e| e.0).min().expect("non-empty");
            for e in &items {
                self.buckets[Self::bucket(self.last, e.0)].push(*e);
            }
            // Keep the allocation for reuse.
            let mut items = items;
            items.clear();
            if self.buckets[i].is_empty() {
                self.buckets[i] = items;
            }
        }
        Some(self.last as i64)
    }

    fn pop(&mut self) -> Option<(i64, u8, u32)> {
        self.min_key()?;
        let (key, id, kind) = self.buckets[0].pop().expect("min_key filled bucket 0");
        self.len -= 1;
        Some((key as i64, kind, id))
    }
}

/// Runs [`solve`] on a thread with a large stack: blossom recursion (augment, expand) can nest
/// as deep as the blossom hierarchy, which long chains make deep: at most n/2 levels of two
/// small frames each, so 512 bytes per vertex (16 MiB to 1 GiB). The stack is mapped lazily,
/// but a 1 GiB one cost about 0.3 ms to set up on a 20,000-triangle mesh, against 6 ms of
/// matching.
pub(super) fn solve_on_big_stack(n: usize, edges: &[Edge], mode: Mode) -> Solution {
    if n < 4096 {
        return solve(n, edges, mode);
    }
    std::thread::scope(|s| {
        std::thread::Builder::new()
            .stack_size((n * 512).clamp(16 << 20, 1 << 30))
            .spawn_scoped(s, || solve(n, edges, mode))
            .expect("spawning the matching thread")
            .join()
            .expect("the matching thread panicked")
    })
}

/// Maximum-weight matching of one graph (edges of positive weight). Returns each vertex's
/// partner, the vertex duals and the blossoms with positive dual (leaves, dual).
pub(super) fn solve(n: usize, edges: &[Edge], mode: Mode) -> Solution {
    if n == 0 {
        return Solution { mate: Vec::new(), dual: Vec::new(), blossoms: Vec::new() };
    }
    let mut s = Solver::new(n, edges, mode);
    s.run();

    let mate = s.mate.iter().map(|&p| (p != NONE).then(|| s.endpoint(p as usize))).collect();
    let mut blossoms = Vec::new();
    for b in n..s.node.len() {
        if s.blossombase[b] >= 0 && s.node[b].dual > 0 {
            let mut leaves = Vec::new();
            s.leaves(b as u32, &mut leaves);
            blossoms.push((leaves, s.node[b].dual));
        }
    }
    Solution { mate, dual: s.node[..n].iter().map(|x| x.dual).collect(), blossoms }
}

/// `rayon::join(a, b)` if `parallel`, else `(a(), b())` on this thread.
fn join_if<A: Send, B: Send>(parallel: bool, a: impl FnOnce() -> A + Send, b: impl FnOnce() -> B + Send) -> (A, B) {
    if parallel { rayon::join(a, b) } else { (a(), b()) }
}

/// An edge in the opening's order: `key = W − weight`, then edge index `k`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct OpeningEdge {
    key: i64,
    k: u32,
    u: u32,
    v: u32,
}

/// The edges in the order `(W − weight, index)`, heaviest first, ties by index, sorted lazily:
/// the opening usually stops after a small share of the edges (a sixth on an isotropic
/// sphere), so the edges are bucketed by the top bits of their key (up to 11) in one stable
/// counting pass, and each bucket is sorted only when the opening reaches it. The sequence is that of
/// `opening_order_reference`, the full comparison sort (the tests compare the two).
#[derive(Debug)]
struct OpeningOrder {
    items: Vec<OpeningEdge>,
    /// `items[bucket_start[b]..bucket_start[b + 1]]` is bucket `b`.
    bucket_start: Vec<usize>,
    /// Buckets before this one are sorted.
    next_bucket: usize,
}

impl OpeningOrder {
    /// At most 2^11 buckets, and about one per 8 edges (a graph's components are solved one
    /// by one, and most are small: their buckets must cost nothing).
    const MAX_BITS: u32 = 11;

    fn new(edges: &[Edge], w_max: i64) -> Self {
        let key = |e: &Edge| w_max - e.2;
        let bits = (usize::BITS - (edges.len() / 8).leading_zeros()).min(Self::MAX_BITS);
        let lo = edges.iter().map(key).min().unwrap_or(0);
        let range = edges.iter().map(|e| (key(e) - lo) as u64).max().unwrap_or(0);
        let shift = (64 - range.leading_zeros()).saturating_sub(bits);
        let bucket = |key: i64| ((key - lo) as u64 >> shift) as usize;
        let mut bucket_start = vec![0usize; (1 << bits) + 1];
        for e in edges {
            bucket_start[bucket(key(e)) + 1] += 1;
        }
        for b in 0..1 << bits {
            bucket_start[b + 1] += bucket_start[b];
        }
        let mut fill = bucket_start.clone();
        let mut items = vec![OpeningEdge::default(); edges.len()];
        for (k, e) in edges.iter().enumerate() {
            let slot = &mut fill[bucket(key(e))];
            items[*slot] = OpeningEdge { key: key(e), k: k as u32, u: e.0, v: e.1 };
            *slot += 1;
        }
        Self { items, bucket_start, next_bucket: 0 }
    }

    /// Entry `i` of the sorted sequence; entries are asked for in increasing `i`.
    fn get(&mut self, i: usize) -> Option<OpeningEdge> {
        while i >= self.bucket_start[self.next_bucket] && self.next_bucket + 1 < self.bucket_start.len() {
            let (a, b) = (self.bucket_start[self.next_bucket], self.bucket_start[self.next_bucket + 1]);
            // In index order already (the counting pass is stable); keys with the index are
            // unique, so the unstable sort is deterministic.
            self.items[a..b].sort_unstable_by_key(|e| (e.key, e.k));
            self.next_bucket += 1;
        }
        self.items.get(i).copied()
    }
}

/// The opening's order by one comparison sort: the reference of [`OpeningOrder`].
#[cfg(test)]
fn opening_order_reference(edges: &[Edge], w_max: i64) -> Vec<OpeningEdge> {
    let mut items: Vec<OpeningEdge> = edges.iter().enumerate().map(|(k, e)| OpeningEdge { key: w_max - e.2, k: k as u32, u: e.0, v: e.1 }).collect();
    rayon::slice::ParallelSliceMut::par_sort_unstable_by_key(&mut items[..], |e| (e.key, e.k));
    items
}

impl Solver {
    fn new(n: usize, edges: &[Edge], mode: Mode) -> Self {
        let m = edges.len();
        let max_weight = edges.iter().map(|e| e.2).max().unwrap_or(0).max(0);
        // The neighbour lists (a sequential counting sort) are built on one thread while the
        // edge, vertex and opening records are made on the other; small graphs (most components
        // of a mesh graph that is not connected) on this thread alone.
        let ((edge, node, blossombase, opening), (nb_start, neighbend)) = join_if(
            m >= 1 << 14,
            || {
                let edge: Vec<EdgeRec> = edges.iter().map(|&(i, j, weight)| EdgeRec { ends: [i, j], weight, queued: i64::MAX, allowed: false }).collect();
                let blossombase: Vec<i64> = (0..n as i64).collect();
                // Vertices now; blossoms are appended as they are first formed (most graphs need few).
                let node: Vec<Node> = (0..n as u32).map(|v| Node { dual: max_weight, inblossom: v, ..Node::UNUSED }).collect();
                let opening = (mode == Mode::Heap).then(|| OpeningOrder::new(edges, max_weight));
                (edge, node, blossombase, opening)
            },
            || {
                let mut nb_start = vec![0u32; n + 1];
                for &(i, j, _) in edges {
                    nb_start[i as usize + 1] += 1;
                    nb_start[j as usize + 1] += 1;
                }
                for v in 0..n {
                    nb_start[v + 1] += nb_start[v];
                }
                let mut fill: Vec<u32> = nb_start[..n].to_vec();
                let mut neighbend = vec![0u32; 2 * m];
                for (k, &(i, j, _)) in edges.iter().enumerate() {
                    neighbend[fill[i as usize] as usize] = 2 * k as u32 + 1;
                    fill[i as usize] += 1;
                    neighbend[fill[j as usize] as usize] = 2 * k as u32;
                    fill[j as usize] += 1;
                }
                (nb_start, neighbend)
            },
        );
        Self {
            n,
            edge,
            neighbend,
            nb_start,
            mate: vec![NONE; n],
            node,
            blossomchilds: Vec::new(),
            blossombase,
            blossomendps: Vec::new(),
            // Best edges and their scratch exist in Restart mode only (Heap mode keeps events).
            bestedge: if mode == Mode::Restart { vec![NONE; 2 * n] } else { Vec::new() },
            // Only Restart mode keeps per-blossom best-edge lists.
            blossombestedges: if mode == Mode::Restart { vec![None; 2 * n] } else { Vec::new() },
            unusedblossoms: Vec::new(),
            queue: Vec::new(),
            edge_queue: Vec::new(),
            bestedgeto: if mode == Mode::Restart { vec![NONE; 2 * n] } else { Vec::new() },
            touched: Vec::new(),
            mode,
            tree_lists: Vec::new(),
            free_lists: Vec::new(),
            singleton: Vec::new(),
            path: Vec::new(),
            scratch: Vec::new(),
            region: Vec::new(),
            now: 0,
            events: RadixQueue::default(),
            deadline: 0,
            bqueued: Vec::new(),
            opening,
        }
    }

    /// Heap mode: schedules an event, unless the edge or blossom already has an earlier one
    /// (entries are never late, so the earliest is the one that matters: it is re-examined when
    /// it pops).
    fn schedule(&mut self, time: i64, kind: u8, id: usize) {
        let slot = self.queued_mut(kind, id);
        if time < *slot {
            *slot = time;
            self.events.push(time, kind, id as u32);
        }
    }

    /// Forgets the best edge of `x` (Restart mode; Heap mode keeps none).
    fn clear_bestedge(&mut self, x: usize) {
        if let Some(e) = self.bestedge.get_mut(x) {
            *e = NONE;
        }
    }

    /// The live event key of edge `id` (kinds 2, 3) or blossom `id` (kind 4).
    fn queued_mut(&mut self, kind: u8, id: usize) -> &mut i64 {
        if kind == 4 { &mut self.bqueued[id - self.n] } else { &mut self.edge[id].queued }
    }

    /// The vertex at endpoint `p` (edge `p / 2`, end `p % 2`).
    fn endpoint(&self, p: usize) -> u32 {
        self.edge[p >> 1].ends[p & 1]
    }

    /// Edge `k` as `(u, v, weight)`.
    fn edge_of(&self, k: usize) -> (u32, u32, i64) {
        let e = &self.edge[k];
        (e.ends[0], e.ends[1], e.weight)
    }

    /// The index range of `v`'s remote endpoints in `neighbend`.
    fn nbrange(&self, v: usize) -> std::ops::Range<usize> {
        self.nb_start[v] as usize..self.nb_start[v + 1] as usize
    }

    /// Whether trees persist across augmentations (everything but `Restart`).
    fn persistent(&self) -> bool {
        self.mode != Mode::Restart
    }

    /// The rate at which the vertex duals of a top-level blossom with this label change.
    fn rate(label: u8) -> i64 {
        match label & 3 {
            1 => -1,
            2 => 1,
            _ => 0,
        }
    }

    /// The current dual of vertex `v`.
    fn vdual(&self, v: usize) -> i64 {
        let b = self.node[v].inblossom as usize;
        self.node[v].dual + Self::rate(self.node[b].label) * (self.now - self.node[b].stamp)
    }

    /// The current dual of a top-level blossom `b`.
    fn bdual(&self, b: usize) -> i64 {
        self.node[b].dual - Self::rate(self.node[b].label) * (self.now - self.node[b].stamp)
    }

    /// Makes the stored duals of top-level blossom `b` (and its vertices) exact at `now`.
    /// Called before its label or its place in the hierarchy changes.
    fn settle(&mut self, b: usize) {
        let delta = (self.now - self.node[b].stamp) * Self::rate(self.node[b].label);
        self.node[b].stamp = self.now;
        if delta == 0 {
            return;
        }
        let mut leaves = std::mem::take(&mut self.scratch);
        leaves.clear();
        self.leaves(b as u32, &mut leaves);
        for &v in &leaves {
            self.node[v as usize].dual += delta;
        }
        self.scratch = leaves;
        if b >= self.n {
            self.node[b].dual -= delta;
        }
    }

    fn slack(&self, k: usize) -> i64 {
        let (i, j, w) = self.edge_of(k);
        self.vdual(i as usize) + self.vdual(j as usize) - 2 * w
    }

    /// The vertices inside blossom (or vertex) `b`, appended to `out`.
    fn leaves(&self, b: u32, out: &mut Vec<u32>) {
        if (b as usize) < self.n {
            out.push(b);
            return;
        }
        let mut stack = vec![b];
        while let Some(t) = stack.pop() {
            if (t as usize) < self.n {
                out.push(t);
            } else {
                stack.extend(self.blossomchilds[t as usize - self.n].iter().rev());
            }
        }
    }

    fn leaves_vec(&self, b: u32) -> Vec<u32> {
        let mut out = Vec::new();
        self.leaves(b, &mut out);
        out
    }

    /// Labels the top-level blossom of vertex `w` with `t` (1 = S, 2 = T), reached through
    /// endpoint `p`; a T-blossom's mate becomes S.
    fn assign_label(&mut self, w: u32, t: u8, p: i64) {
        let b = self.node[w as usize].inblossom as usize;
        debug_assert!(self.node[w as usize].label == 0 && self.node[b].label == 0);
        self.settle(b);
        if t == 2 && b >= self.n && self.mode == Mode::Heap {
            self.schedule(self.now + self.node[b].dual, 4, b);
        }
        self.node[w as usize].label = t;
        self.node[b].label = t;
        self.node[w as usize].labelend = narrow(p);
        self.node[b].labelend = narrow(p);
        self.clear_bestedge(w as usize);
        self.clear_bestedge(b);
        let root = if p == NONE { w } else { self.node[self.node[self.endpoint(p as usize) as usize].inblossom as usize].tree_root };
        self.join_tree(b, root);
        if t == 1 {
            let mut queue = std::mem::take(&mut self.queue);
            self.leaves(b as u32, &mut queue);
            self.queue = queue;
        } else {
            let base = self.blossombase[b] as usize;
            let mp = self.mate[base];
            debug_assert!(mp >= 0, "a T-blossom's base is matched");
            self.assign_label(self.endpoint(mp as usize), 1, mp ^ 1);
        }
    }

    /// Records top-level blossom `b` as labelled in the tree of `root`. A tree that is still its
    /// root alone (most trees are, on meshes) keeps no list: its slot reads [`SINGLETON`] and
    /// its one member is the root's top-level blossom. The list is made when a second member
    /// joins, so the common case allocates nothing and touches no list.
    fn join_tree(&mut self, b: usize, root: u32) {
        self.node[b].tree_root = root;
        if !self.persistent() {
            return;
        }
        let slot = self.node[root as usize].tree_slot;
        if slot == NO_TREE && b == self.node[root as usize].inblossom as usize {
            self.node[root as usize].tree_slot = SINGLETON;
            return;
        }
        let slot = if slot == NO_TREE || slot == SINGLETON {
            let fresh = self.free_lists.pop().unwrap_or_else(|| {
                self.tree_lists.push(Vec::new());
                self.tree_lists.len() as u32 - 1
            });
            if slot == SINGLETON {
                // The first member (joins always precede the hierarchy changes they record).
                let first = self.node[root as usize].inblossom;
                self.tree_lists[fresh as usize].push(first);
            }
            self.node[root as usize].tree_slot = fresh;
            fresh
        } else {
            slot
        };
        self.tree_lists[slot as usize].push(b as u32);
    }

    /// Traces back from `v` and `w` (both S) to a common blossom base (returned) or to two
    /// different roots (returns NONE: an augmenting path exists).
    fn scan_blossom(&mut self, v: u32, w: u32) -> i64 {
        let mut path = std::mem::take(&mut self.path);
        path.clear();
        let mut base = NONE;
        let (mut v, mut w) = (v as i64, w as i64);
        while v != NONE || w != NONE {
            let mut b = self.node[v as usize].inblossom as usize;
            if self.node[b].label & 4 != 0 {
                base = self.blossombase[b];
                break;
            }
            debug_assert_eq!(self.node[b].label, 1);
            path.push(b);
            self.node[b].label = 5;
            if i64::from(self.node[b].labelend) == NONE {
                v = NONE;
            } else {
                v = i64::from(self.endpoint(i64::from(self.node[b].labelend) as usize));
                b = self.node[v as usize].inblossom as usize;
                debug_assert_eq!(self.node[b].label, 2);
                v = i64::from(self.endpoint(i64::from(self.node[b].labelend) as usize));
            }
            if w != NONE {
                std::mem::swap(&mut v, &mut w);
            }
        }
        for &b in &path {
            self.node[b].label = 1;
        }
        self.path = path;
        base
    }

    /// Shrinks the cycle closed by edge `k` through `base` into a new S-blossom.
    fn add_blossom(&mut self, base: u32, k: usize) {
        let (v, w, _) = self.edge_of(k);
        let bb = self.node[base as usize].inblossom;
        let mut bv = self.node[v as usize].inblossom;
        let mut bw = self.node[w as usize].inblossom;
        let b = match self.unusedblossoms.pop() {
            Some(b) => b as usize,
            None => {
                // A new blossom id: the per-blossom state grows by one.
                let b = self.node.len();
                debug_assert!(b < 2 * self.n, "at most n blossoms exist at once");
                self.node.push(Node { dual: 0, ..Node::UNUSED });
                self.blossombase.push(NONE);
                self.blossomchilds.push(Vec::new());
                self.blossomendps.push(Vec::new());
                self.bqueued.push(i64::MAX);
                b
            }
        };
        self.blossombase[b] = i64::from(base);
        self.node[b].blossomparent = narrow(NONE);
        self.node[bb as usize].blossomparent = narrow(b as i64);
        let mut path: Vec<u32> = Vec::new();
        let mut endps: Vec<u32> = Vec::new();
        while bv != bb {
            self.node[bv as usize].blossomparent = narrow(b as i64);
            path.push(bv);
            let le = i64::from(self.node[bv as usize].labelend);
            endps.push(le as u32);
            let vv = self.endpoint(le as usize);
            bv = self.node[vv as usize].inblossom;
        }
        path.push(bb);
        path.reverse();
        endps.reverse();
        endps.push(2 * k as u32);
        while bw != bb {
            self.node[bw as usize].blossomparent = narrow(b as i64);
            path.push(bw);
            let le = i64::from(self.node[bw as usize].labelend);
            endps.push((le ^ 1) as u32);
            let ww = self.endpoint(le as usize);
            bw = self.node[ww as usize].inblossom;
        }
        debug_assert_eq!(self.node[bb as usize].label, 1);
        for &c in &path {
            self.settle(c as usize);
        }
        self.node[b].stamp = self.now;
        self.node[b].label = 1;
        self.node[b].labelend = self.node[bb as usize].labelend;
        self.node[b].dual = 0;
        let root = self.node[bb as usize].tree_root;
        self.join_tree(b, root);
        let leaves = {
            let mut out = Vec::new();
            for &c in &path {
                self.leaves(c, &mut out);
            }
            out
        };
        for &leaf in &leaves {
            if self.node[self.node[leaf as usize].inblossom as usize].label == 2 {
                // A former T-vertex is now inside an S-blossom: scan its edges.
                self.queue.push(leaf);
            }
            self.node[leaf as usize].inblossom = b as u32;
        }
        if self.mode == Mode::Heap {
            // No best-edge bookkeeping: the event heap holds the candidate edges.
            for &child in &path {
                self.clear_bestedge(child as usize);
                self.node[child as usize].label = 0;
                self.node[child as usize].labelend = narrow(NONE);
            }
            self.blossomchilds[b - self.n] = path;
            self.blossomendps[b - self.n] = endps;
            return;
        }
        // The least-slack edge from the new blossom to each neighbouring S-blossom.
        for &child in &path {
            let lists: Vec<Vec<u32>> = match self.blossombestedges[child as usize].take() {
                Some(list) => vec![list],
                None => self
                    .leaves_vec(child)
                    .iter()
                    .map(|&leaf| self.neighbend[self.nbrange(leaf as usize)].iter().map(|&p| p / 2).collect())
                    .collect(),
            };
            for list in lists {
                for k in list {
                    // The end of edge k outside the new blossom (if either is).
                    let (i, j, _) = self.edge_of(k as usize);
                    let outside = if self.node[j as usize].inblossom as usize == b { i } else { j };
                    let bj = self.node[outside as usize].inblossom as usize;
                    if bj != b && self.node[bj].label == 1 {
                        let cur = self.bestedgeto[bj];
                        if cur == NONE {
                            self.touched.push(bj as u32);
                        }
                        if cur == NONE || self.slack(k as usize) < self.slack(cur as usize) {
                            self.bestedgeto[bj] = i64::from(k);
                        }
                    }
                }
            }
            self.clear_bestedge(child as usize);
            // A child's own label is meaningless inside the blossom, and must read as 0 should
            // the blossom be expanded as a T-blossom later (in Restart mode the stage reset
            // guarantees that; in Heap mode a blossom can be relabelled within one stage).
            self.node[child as usize].label = 0;
            self.node[child as usize].labelend = narrow(NONE);
        }
        let mut best_list = Vec::with_capacity(self.touched.len());
        let touched = std::mem::take(&mut self.touched);
        for &bj in &touched {
            best_list.push(self.bestedgeto[bj as usize] as u32);
            self.bestedgeto[bj as usize] = NONE;
        }
        self.touched = touched;
        self.touched.clear();
        // Deterministic order: by edge index.
        best_list.sort_unstable();
        self.clear_bestedge(b);
        for &k in &best_list {
            let cur = self.bestedge[b];
            if cur == NONE || self.slack(k as usize) < self.slack(cur as usize) {
                self.bestedge[b] = i64::from(k);
            }
        }
        self.blossombestedges[b] = Some(best_list);
        self.blossomchilds[b - self.n] = path;
        self.blossomendps[b - self.n] = endps;
    }

    /// Expands blossom `b` into its children; in mid-stage (`endstage == false`) a T-blossom's
    /// children on the even path are relabelled.
    fn expand_blossom(&mut self, b: usize, endstage: bool) {
        self.settle(b);
        let childs = self.blossomchilds[b - self.n].clone();
        for &s in &childs {
            let s = s as usize;
            self.node[s].blossomparent = narrow(NONE);
            self.node[s].stamp = self.now;
            if s < self.n {
                self.node[s].inblossom = s as u32;
            } else if endstage && self.node[s].dual == 0 {
                self.expand_blossom(s, endstage);
            } else {
                for leaf in self.leaves_vec(s as u32) {
                    self.node[leaf as usize].inblossom = s as u32;
                }
            }
        }
        if !endstage && self.node[b].label == 2 {
            let len = childs.len() as i64;
            let at = |j: i64| childs[j.rem_euclid(len) as usize];
            let endps = self.blossomendps[b - self.n].clone();
            let endp_at = |j: i64| endps[j.rem_euclid(len) as usize];
            let entry_vertex = self.endpoint((i64::from(self.node[b].labelend) ^ 1) as usize);
            let entrychild = self.node[entry_vertex as usize].inblossom;
            let mut j = childs.iter().position(|&c| c == entrychild).expect("the entry child is a child") as i64;
            let (jstep, endptrick): (i64, i64) = if j & 1 != 0 {
                j -= len;
                (1, 0)
            } else {
                (-1, 1)
            };
            let mut p = i64::from(self.node[b].labelend);
            while j != 0 {
                let v1 = self.endpoint((p ^ 1) as usize);
                self.node[v1 as usize].label = 0;
                let q = i64::from(endp_at(j - endptrick)) ^ endptrick ^ 1;
                let v2 = self.endpoint(q as usize);
                self.node[v2 as usize].label = 0;
                self.assign_label(v1, 2, p);
                self.edge[(endp_at(j - endptrick) / 2) as usize].allowed = true;
                j += jstep;
                p = i64::from(endp_at(j - endptrick)) ^ endptrick;
                self.edge[(p / 2) as usize].allowed = true;
                j += jstep;
            }
            let bv = at(j) as usize;
            let v = self.endpoint((p ^ 1) as usize) as usize;
            self.node[v].label = 2;
            self.node[bv].label = 2;
            self.node[v].labelend = narrow(p);
            self.node[bv].labelend = narrow(p);
            self.clear_bestedge(bv);
            if bv >= self.n && self.mode == Mode::Heap {
                self.schedule(self.now + self.node[bv].dual, 4, bv);
            }
            let root = self.node[b].tree_root;
            self.join_tree(bv, root);
            j += jstep;
            while at(j) != entrychild {
                let bv = at(j);
                if self.node[bv as usize].label == 1 {
                    j += jstep;
                    continue;
                }
                let labelled = self.leaves_vec(bv).into_iter().find(|&v| self.node[v as usize].label != 0);
                if let Some(v) = labelled {
                    debug_assert_eq!(self.node[v as usize].label, 2);
                    debug_assert_eq!(self.node[v as usize].inblossom, bv);
                    self.node[v as usize].label = 0;
                    let base = self.blossombase[bv as usize] as usize;
                    let partner = self.endpoint(self.mate[base] as usize);
                    self.node[partner as usize].label = 0;
                    let le = i64::from(self.node[v as usize].labelend);
                    self.assign_label(v, 2, le);
                }
                j += jstep;
            }
            if self.mode == Mode::Heap {
                // Children left unlabelled need the S–free events of their vertices (their S
                // neighbours will not rescan them).
                for &c in &childs {
                    if self.node[c as usize].label != 0 {
                        continue;
                    }
                    for v in self.leaves_vec(c) {
                        for idx in self.nbrange(v as usize) {
                            let p = self.neighbend[idx];
                            let u = self.endpoint(p as usize) as usize;
                            if self.node[self.node[u].inblossom as usize].label == 1 {
                                let k = (p / 2) as usize;
                                let t = self.now + self.slack(k);
                                self.schedule(t, 2, k);
                            }
                        }
                    }
                }
            }
        }
        self.node[b].label = 0;
        self.node[b].labelend = narrow(NONE);
        self.blossomchilds[b - self.n].clear();
        self.blossomendps[b - self.n].clear();
        self.blossombase[b] = NONE;
        if let Some(list) = self.blossombestedges.get_mut(b) {
            *list = None;
        }
        self.clear_bestedge(b);
        self.unusedblossoms.push(b as u32);
    }

    /// Swaps matched and unmatched edges along the even path from vertex `v` to the base of
    /// blossom `b`, and makes `v`'s child the new base.
    fn augment_blossom(&mut self, b: usize, v: u32) {
        let mut t = v as usize;
        while i64::from(self.node[t].blossomparent) != b as i64 {
            t = i64::from(self.node[t].blossomparent) as usize;
        }
        if t >= self.n {
            self.augment_blossom(t, v);
        }
        let len = self.blossomchilds[b - self.n].len() as i64;
        let i = self.blossomchilds[b - self.n].iter().position(|&c| c as usize == t).expect("t is a child of b") as i64;
        let mut j = i;
        let (jstep, endptrick): (i64, i64) = if i & 1 != 0 {
            j -= len;
            (1, 0)
        } else {
            (-1, 1)
        };
        while j != 0 {
            j += jstep;
            let t1 = self.blossomchilds[b - self.n][j.rem_euclid(len) as usize] as usize;
            let p = i64::from(self.blossomendps[b - self.n][(j - endptrick).rem_euclid(len) as usize]) ^ endptrick;
            if t1 >= self.n {
                self.augment_blossom(t1, self.endpoint(p as usize));
            }
            j += jstep;
            let t2 = self.blossomchilds[b - self.n][j.rem_euclid(len) as usize] as usize;
            if t2 >= self.n {
                self.augment_blossom(t2, self.endpoint((p ^ 1) as usize));
            }
            let (a, b) = (self.endpoint(p as usize) as usize, self.endpoint((p ^ 1) as usize) as usize);
            self.mate[a] = p ^ 1;
            self.mate[b] = p;
        }
        self.blossomchilds[b - self.n].rotate_left(i as usize);
        self.blossomendps[b - self.n].rotate_left(i as usize);
        self.blossombase[b] = self.blossombase[self.blossomchilds[b - self.n][0] as usize];
        debug_assert_eq!(self.blossombase[b], i64::from(v));
    }

    /// Augments along the path through edge `k` between two S-vertices of different trees.
    fn augment_matching(&mut self, k: usize) {
        let (v, w, _) = self.edge_of(k);
        for (s0, p0) in [(v, 2 * k as i64 + 1), (w, 2 * k as i64)] {
            let (mut s, mut p) = (s0, p0);
            loop {
                let bs = self.node[s as usize].inblossom as usize;
                debug_assert_eq!(self.node[bs].label, 1);
                if bs >= self.n {
                    self.augment_blossom(bs, s);
                }
                self.mate[s as usize] = p;
                if i64::from(self.node[bs].labelend) == NONE {
                    break;
                }
                let t = self.endpoint(i64::from(self.node[bs].labelend) as usize);
                let bt = self.node[t as usize].inblossom as usize;
                debug_assert_eq!(self.node[bt].label, 2);
                let le = i64::from(self.node[bt].labelend);
                s = self.endpoint(le as usize);
                let j = self.endpoint((le ^ 1) as usize);
                if bt >= self.n {
                    self.augment_blossom(bt, j);
                }
                self.mate[j as usize] = le;
                p = le ^ 1;
            }
        }
    }

    /// Clears the label, tree and best-edge state of a top-level blossom (or vertex).
    fn unlabel(&mut self, b: usize) {
        self.node[b].label = 0;
        self.node[b].labelend = narrow(NONE);
        self.clear_bestedge(b);
        self.node[b].tree_root = u32::MAX;
        if let Some(list) = self.blossombestedges.get_mut(b) {
            *list = None;
        }
    }

    /// After an augmentation between the trees rooted at `roots`: unlabels them (their vertices
    /// are all matched now), expands their S-blossoms whose dual is zero, forgets the tightness
    /// cache around them, and rescans the S-vertices next to them.
    fn dissolve(&mut self, roots: [u32; 2]) {
        let mut region = std::mem::take(&mut self.region);
        region.clear();
        for root in roots {
            let slot = std::mem::replace(&mut self.node[root as usize].tree_slot, NO_TREE);
            let members = match slot {
                NO_TREE => continue,
                SINGLETON => {
                    let mut one = std::mem::take(&mut self.singleton);
                    one.clear();
                    one.push(self.node[root as usize].inblossom);
                    one
                }
                _ => std::mem::take(&mut self.tree_lists[slot as usize]),
            };
            for &b in &members {
                let bu = b as usize;
                let top = i64::from(self.node[bu].blossomparent) == NONE && (bu < self.n || self.blossombase[bu] >= 0);
                if !top || self.node[bu].label == 0 || self.node[bu].tree_root != root {
                    continue;
                }
                let was_s = self.node[bu].label == 1;
                self.settle(bu);
                let first = region.len();
                self.leaves(b, &mut region);
                for &v in &region[first..] {
                    self.node[v as usize].label = 0;
                    self.node[v as usize].labelend = narrow(NONE);
                    self.clear_bestedge(v as usize);
                }
                self.unlabel(bu);
                if bu >= self.n && was_s && self.node[bu].dual == 0 {
                    self.expand_blossom(bu, true);
                }
            }
            let mut members = members;
            members.clear();
            if slot == SINGLETON {
                self.singleton = members;
            } else {
                self.tree_lists[slot as usize] = members;
                self.free_lists.push(slot);
            }
        }
        // Expansion made child blossoms top-level; their labels are from before they merged.
        for &v in &region {
            self.unlabel(self.node[v as usize].inblossom as usize);
        }
        for &v in &region {
            for idx in self.nbrange(v as usize) {
                let p = self.neighbend[idx];
                self.edge[(p / 2) as usize].allowed = false;
                let w = self.endpoint(p as usize) as usize;
                let bw = self.node[w].inblossom as usize;
                // A vertex label inside a surviving T-blossom that was justified by an edge from
                // the dissolved region is void now.
                let le = i64::from(self.node[w].labelend);
                if self.node[w].label == 2 && le != NONE && self.endpoint(le as usize) == v && i64::from(self.node[bw].labelend) != le {
                    self.node[w].label = 0;
                    self.node[w].labelend = narrow(NONE);
                }
                if self.node[bw].label == 1 {
                    // An S-vertex next to the region: its edge to `v` is an S–free edge now.
                    // Only that edge changed, so it is scheduled here rather than by a rescan
                    // of all of `w`'s edges; a tight one is left to the scan (which labels `v`).
                    let k = (p / 2) as usize;
                    let slack = self.slack(k);
                    if slack <= 0 {
                        self.queue.push(w as u32);
                    } else {
                        self.schedule(self.now + slack, 2, k);
                    }
                }
            }
        }
        self.region = region;
    }

    /// Runs the opening of the algorithm in O(m log m) with an event heap instead of one O(n)
    /// dual update per event. While every labelled blossom is a free singleton S-vertex, all
    /// free vertices share the dual `W − Δ`, so an S–S edge becomes tight at `Δ = W − w` (a fixed
    /// key: heaviest first, as in greedy) and is matched at once (both ends keep the dual `w`,
    /// making it tight); an edge from a free vertex to a matched one becomes tight at
    /// `Δ = W + y_m − 2w`. The phase stops before the first such S–matched event (a tree
    /// would grow) or at `Δ = W`. The state it leaves — matched edges tight, every edge covered,
    /// all free vertices at the same and smallest dual — is exactly what the algorithm would
    /// have reached by its own dual updates, so the search continues from there.
    fn greedy_opening(&mut self) {
        use std::cmp::Reverse;
        use std::collections::BinaryHeap;
        let w_max = self.node[0].dual;
        // Events `(key, 0 = S–S edge | 1 = S–matched edge, edge index)` in increasing order:
        // the S–S keys are fixed, so they come from one sorted array; S–matched events arise as
        // edges are matched and go through a heap. The two streams merge by the same tuple order
        // one heap over both would pop. The sorted entries carry their endpoints and a bit set
        // marks the free vertices, so an entry whose ends are taken costs no edge or vertex read.
        let mut fixed = self.opening.take().unwrap_or_else(|| OpeningOrder::new(&[], w_max));
        let mut free = vec![u64::MAX; self.n.div_ceil(64)];
        let is_free = |free: &[u64], v: u32| free[v as usize / 64] >> (v % 64) & 1 == 1;
        let mut next = 0;
        let mut heap: BinaryHeap<Reverse<(i64, u32)>> = BinaryHeap::new();
        let mut now = 0;
        loop {
            let entry = fixed.get(next);
            let a = entry.map(|e| (e.key, 0u8, e.k));
            let b = heap.peek().map(|&Reverse((key, k))| (key, 1u8, k));
            let Some((key, kind, k)) = (match (a, b) {
                (Some(x), Some(y)) => Some(x.min(y)),
                (x, y) => x.or(y),
            }) else {
                break;
            };
            if key > w_max {
                break;
            }
            if kind == 1 {
                let [u, v] = self.edge[k as usize].ends;
                if is_free(&free, u) || is_free(&free, v) {
                    break; // A free vertex reaches a matched one: trees would grow from here.
                }
                heap.pop();
                continue;
            }
            // An S–S event is always `entry`.
            let Some(OpeningEdge { u, v, .. }) = entry else { break };
            next += 1;
            if !(is_free(&free, u) && is_free(&free, v)) {
                continue;
            }
            now = key;
            let w = w_max - key;
            self.mate[u as usize] = 2 * i64::from(k) + 1;
            self.mate[v as usize] = 2 * i64::from(k);
            self.node[u as usize].dual = w;
            self.node[v as usize].dual = w;
            for end in [u, v] {
                free[end as usize / 64] &= !(1 << (end % 64));
            }
            for end in [u, v] {
                for idx in self.nbrange(end as usize) {
                    let p = self.neighbend[idx];
                    let x = self.endpoint(p as usize);
                    if is_free(&free, x) {
                        let wx = self.edge[(p / 2) as usize].weight;
                        heap.push(Reverse((w_max + w - 2 * wx, p / 2)));
                    }
                }
            }
        }
        for v in 0..self.n {
            if self.mate[v] == NONE {
                self.node[v].dual = w_max - now;
            }
        }
    }

    /// One dual adjustment, scanning every vertex and blossom (the reference): returns the
    /// kind of δ chosen (1 free duals reach zero, 2 S–free edge, 3 S–S edge, 4 T-blossom) with
    /// its edge or blossom, after applying it.
    fn dual_step_full(&mut self) -> (u8, i64, i64) {
        let n = self.n;
        let mut delta = self.node[..n].iter().map(|x| x.dual).min().unwrap_or(0);
        let mut delta_type = 1;
        let mut delta_edge = NONE;
        let mut delta_blossom = NONE;
        for v in 0..n {
            if self.node[self.node[v].inblossom as usize].label == 0 && self.bestedge[v] != NONE {
                let d = self.slack(self.bestedge[v] as usize);
                if d < delta {
                    delta = d;
                    delta_type = 2;
                    delta_edge = self.bestedge[v];
                }
            }
        }
        for b in 0..self.node.len() {
            if i64::from(self.node[b].blossomparent) == NONE && self.node[b].label == 1 && self.bestedge[b] != NONE {
                let kslack = self.slack(self.bestedge[b] as usize);
                debug_assert_eq!(kslack % 2, 0, "S–S slack is even with integer weights");
                let d = kslack / 2;
                if d < delta {
                    delta = d;
                    delta_type = 3;
                    delta_edge = self.bestedge[b];
                }
            }
        }
        for b in n..self.node.len() {
            if self.blossombase[b] >= 0 && i64::from(self.node[b].blossomparent) == NONE && self.node[b].label == 2 && self.node[b].dual < delta {
                delta = self.node[b].dual;
                delta_type = 4;
                delta_blossom = b as i64;
            }
        }
        for v in 0..n {
            match self.node[self.node[v].inblossom as usize].label {
                1 => self.node[v].dual -= delta,
                2 => self.node[v].dual += delta,
                _ => {}
            }
        }
        for b in n..self.node.len() {
            if self.blossombase[b] >= 0 && i64::from(self.node[b].blossomparent) == NONE {
                match self.node[b].label {
                    1 => self.node[b].dual += delta,
                    2 => self.node[b].dual -= delta,
                    _ => {}
                }
            }
        }
        (delta_type, delta_edge, delta_blossom)
    }
    /// The dual adjustment of `Heap` mode: the earliest valid event (ties go to δ₁, as in the
    /// scans), `now` advanced to it. Stale entries (their edge or blossom changed) are dropped;
    /// early ones (a rate fell since they were pushed) go back with their true time. An entry is
    /// never late: whenever a slack starts falling faster, the vertex concerned is rescanned and
    /// pushes a new entry.
    fn heap_step(&mut self) -> (u8, i64, i64) {
        while let Some(key) = self.events.min_key() {
            if key >= self.deadline {
                break;
            }
            let (key, kind, id) = self.events.pop().expect("min_key found an entry");
            let id = id as usize;
            let slot = self.queued_mut(kind, id);
            if *slot != key {
                continue; // Superseded by an earlier entry.
            }
            *slot = i64::MAX;
            // The event is re-derived from the current labels (the kind it was pushed with may
            // be out of date).
            let due = match kind {
                2 | 3 => {
                    if self.edge[id].allowed {
                        continue;
                    }
                    let (i, j, _) = self.edge_of(id);
                    let (bi, bj) = (self.node[i as usize].inblossom as usize, self.node[j as usize].inblossom as usize);
                    let (li, lj) = (self.node[bi].label & 3, self.node[bj].label & 3);
                    if bi == bj {
                        continue;
                    }
                    let slack = self.slack(id);
                    match (li, lj) {
                        (1, 0) | (0, 1) => (self.now + slack, 2),
                        (1, 1) => (self.now + slack / 2, 3),
                        _ => continue,
                    }
                }
                _ => {
                    let live = i64::from(self.node[id].blossomparent) == NONE && self.blossombase[id] >= 0 && self.node[id].label == 2;
                    if !live {
                        continue;
                    }
                    (self.now + self.bdual(id), 4)
                }
            };
            let (time, kind) = due;
            debug_assert!(time >= key, "a late event: key {key}, due {time}");
            if time > key {
                self.schedule(time, kind, id);
                continue;
            }
            self.now = key;
            return match kind {
                4 => (4, NONE, id as i64),
                k => (k, id as i64, NONE),
            };
        }
        self.now = self.deadline;
        (1, NONE, NONE)
    }

    /// Examines edge `p / 2` from S-vertex `v` (`p` its remote endpoint): grows the tree, forms
    /// a blossom or augments if the edge is tight, else records when it will be (Heap mode) or
    /// keeps it as a best edge (Restart mode). Returns whether it augmented (in Heap mode the
    /// two trees are dissolved already; either way `v` is no longer S then).
    fn scan_edge(&mut self, v: u32, p: u32) -> bool {
        let k = (p / 2) as usize;
        let w = self.endpoint(p as usize);
        if self.node[v as usize].inblossom == self.node[w as usize].inblossom {
            return false;
        }
        let mut kslack = 0;
        if !self.edge[k].allowed {
            kslack = self.slack(k);
            if kslack <= 0 {
                self.edge[k].allowed = true;
            }
        }
        let bw = self.node[w as usize].inblossom as usize;
        if self.edge[k].allowed {
            if self.node[bw].label == 0 {
                self.assign_label(w, 2, i64::from(p ^ 1));
            } else if self.node[bw].label == 1 {
                let base = self.scan_blossom(v, w);
                if base >= 0 {
                    self.add_blossom(base as u32, k);
                } else {
                    let roots = [
                        self.node[self.node[v as usize].inblossom as usize].tree_root,
                        self.node[self.node[w as usize].inblossom as usize].tree_root,
                    ];
                    self.augment_matching(k);
                    if self.persistent() {
                        self.dissolve(roots);
                    }
                    return true;
                }
            } else if self.node[w as usize].label == 0 {
                debug_assert_eq!(self.node[bw].label, 2);
                self.node[w as usize].label = 2;
                self.node[w as usize].labelend = narrow(i64::from(p ^ 1));
            }
        } else if self.mode == Mode::Heap {
            match self.node[bw].label {
                1 => self.schedule(self.now + kslack / 2, 3, k),
                0 => self.schedule(self.now + kslack, 2, k),
                _ => {}
            }
        } else if self.node[bw].label == 1 {
            let b = self.node[v as usize].inblossom as usize;
            if self.bestedge[b] == NONE || kslack < self.slack(self.bestedge[b] as usize) {
                self.bestedge[b] = k as i64;
            }
        } else if self.node[w as usize].label == 0
            && (self.bestedge[w as usize] == NONE || kslack < self.slack(self.bestedge[w as usize] as usize))
        {
            self.bestedge[w as usize] = k as i64;
        }
        false
    }

    fn run(&mut self) {
        let n = self.n;
        if self.persistent() {
            self.greedy_opening();
        }
        loop {
            // A new stage: every free vertex is the S-root of its own tree.
            for x in &mut self.node {
                x.label = 0;
            }
            self.bestedge.fill(NONE);
            for b in n..self.node.len() {
                if let Some(list) = self.blossombestedges.get_mut(b) {
                    *list = None;
                }
            }
            for e in &mut self.edge {
                e.allowed = false;
            }
            self.queue.clear();
            self.edge_queue.clear();
            for v in 0..n {
                if self.mate[v] == NONE && self.node[self.node[v].inblossom as usize].label == 0 {
                    self.assign_label(v as u32, 1, NONE);
                }
            }
            if self.mode == Mode::Heap {
                // Free vertices have always been S, so theirs is the smallest dual and it falls
                // at rate 1 until the end: δ₁ is a fixed time.
                self.deadline = (0..n).filter(|&v| self.mate[v] == NONE).map(|v| self.now + self.vdual(v)).min().unwrap_or(self.now);
            }
            let mut augmented = false;
            loop {
                loop {
                    // Single edges made tight by an event go first; then whole vertices. A vertex
                    // of high degree is rescanned only when it is (re)labelled, not once per
                    // event on one of its edges.
                    if let Some((v, p)) = self.edge_queue.pop() {
                        // Heap mode only: an augmentation here has dissolved its two trees
                        // already, and the search goes on.
                        if self.node[self.node[v as usize].inblossom as usize].label == 1 {
                            self.scan_edge(v, p);
                        }
                        continue;
                    }
                    let Some(v) = self.queue.pop() else { break };
                    // After a dissolution the queue may hold vertices that are no longer S.
                    if self.node[self.node[v as usize].inblossom as usize].label != 1 {
                        continue;
                    }
                    for idx in self.nbrange(v as usize) {
                        if self.scan_edge(v, self.neighbend[idx]) {
                            augmented = !self.persistent();
                            break;
                        }
                    }
                    if augmented {
                        break;
                    }
                }
                if augmented {
                    break;
                }
                // No augmenting path with the current duals: find the largest safe dual change.
                let (delta_type, delta_edge, delta_blossom) = match self.mode {
                    Mode::Heap => self.heap_step(),
                    Mode::Restart => self.dual_step_full(),
                };
                match delta_type {
                    1 => break,
                    2 | 3 => {
                        let k = delta_edge as usize;
                        self.edge[k].allowed = true;
                        // The S end (for an S–S edge, either).
                        let (i, j, _) = self.edge_of(k);
                        let (v, p) = if self.node[self.node[i as usize].inblossom as usize].label == 1 { (i, 2 * k + 1) } else { (j, 2 * k) };
                        match self.mode {
                            Mode::Heap => self.edge_queue.push((v, p as u32)),
                            Mode::Restart => self.queue.push(v),
                        }
                    }
                    _ => self.expand_blossom(delta_blossom as usize, false),
                }
            }
            if !augmented {
                // The duals are final: make every stored value exact.
                for b in 0..self.node.len() {
                    if i64::from(self.node[b].blossomparent) == NONE && (b < n || self.blossombase[b] >= 0) {
                        self.settle(b);
                    }
                }
                break;
            }
            // End of stage: expand S-blossoms whose dual reached zero.
            for b in n..self.node.len() {
                if i64::from(self.node[b].blossomparent) == NONE && self.blossombase[b] >= 0 && self.node[b].label == 1 && self.node[b].dual == 0 {
                    self.expand_blossom(b, true);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::RadixQueue;
    use std::cmp::Reverse;
    use std::collections::BinaryHeap;

    /// The opening's lazily sorted buckets give the comparison sort's order.
    #[test]
    fn opening_order_is_the_sorted_order() {
        use super::{Edge, OpeningOrder, opening_order_reference};
        // Few distinct keys (buckets of many ties), many, and keys wider than 32 bits.
        for (spread, seed) in [(7i64, 1u64), (3000, 2), (1 << 30, 3), (1 << 40, 4)] {
            let mut state = seed;
            let edges: Vec<Edge> = (0..5000u32)
                .map(|k| {
                    state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    (k, k + 1, 1 + (state >> 20) as i64 % spread)
                })
                .collect();
            let w_max = edges.iter().map(|e| e.2).max().unwrap();
            let mut lazy = OpeningOrder::new(&edges, w_max);
            let got: Vec<_> = (0..).map_while(|i| lazy.get(i)).collect();
            assert_eq!(got, opening_order_reference(&edges, w_max), "spread {spread}");
        }
    }

    /// The radix queue pops the same keys as a binary heap on monotone push/pop sequences.
    #[test]
    fn radix_queue_matches_a_binary_heap() {
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for _ in 0..20 {
            let (mut q, mut h) = (RadixQueue::default(), BinaryHeap::new());
            let mut now = 0i64;
            for step in 0..5000u32 {
                if next() % 3 != 0 {
                    let key = now + (next() % 1000) as i64 * if next() % 4 == 0 { 1_000_000 } else { 1 };
                    q.push(key, 2, step);
                    h.push(Reverse(key));
                } else if let Some(Reverse(want)) = h.pop() {
                    let (got, _, _) = q.pop().unwrap();
                    assert_eq!(got, want);
                    now = got;
                }
            }
            while let Some(Reverse(want)) = h.pop() {
                assert_eq!(q.pop().unwrap().0, want);
            }
            assert!(q.pop().is_none() && q.min_key().is_none());
        }
    }
}
