"""The Mapper: the one place where the thesis pipeline, the location resolver, revisit detection and storage meet
for each frame. The daemon and ``semslam run-sequence`` both go through it (docs/contracts.md).

Per frame (one storage transaction):

1. semantic description (patch signatures -> Fuzzy ART, learning online -> clusters -> semantic descriptor);
2. the robot's location resolver (thesis 4.1.1): FIS similarity to the robot's reference frame -> new place?;
3. revisit detection (semslam_core.revisit_detector): retrieval over the stored keyframes (the robot's last
   ``revisit.recent_window`` frames excluded), geometric + temporal verification;
4. the map: a verified revisit of place q (q not the robot's current place p) makes the frame join q, adds a
   ``revisit`` edge p-q when the robot was not already following a known route (the loop-closure moment; while
   it follows one, moving between known places adds ``traversal`` edges), makes q the robot's current place and
   re-anchors the robot's resolver on q's reference frame; no place is created. Otherwise a new place (resolver)
   gets a ``traversal`` edge from the previous place;
5. keyframes: every frame that starts a place or is a verified revisit, plus every ``storage.frame_sample_every``-th
   other frame (0: none), stored with their retrieval vectors and added to the retrieval index;
6. short-term memory (ART state, this daemon's owner) is saved (changed row blocks only), the words the frame
   created are appended to the map's vocabulary (``visual_word``, shared by every daemon: the frame's word ids
   are map-wide), long-term memory (patch memory) gets the best-fit patches of the categories the semantic
   description uses (thesis 3.1.2);
7. place words: the frame's word scores (semslam_core.place_words, computed before the lock) are added to its
   place's (storage increments, whatever the frame's kind).

On start the ART network, patch memory, visual vocabulary and retrieval index are restored from the store, and
each robot's current place / reference frame from its robot state, so a restart continues the same map;
``follow()`` (the daemon) keeps index and vocabulary current with other daemons' writes (service/map_follow.py).
One ART network and one map are shared by all robots; each robot has its own resolver, current place and
temporal filter. Thread-safe: a robot's frames are processed one at a time; one internal lock guards the shared
state (ART network, vocabulary, index, memories, robots) and is held only for the steps on it: what depends on
the frame alone (patch signatures, ORB, gradient grid, thumbnail) is computed before it, the geometric
verification of the retrieved candidates and the database write (in decision order) run outside it.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from semslam_core.fuzzy_art import FuzzyART
from semslam_core.patch_grid import patch_view, to_bgr_uint8
from semslam_core.patch_memory import PatchMemory, PatchRecord
from semslam_core.pipeline import FrameDescription, SemanticPipeline
from semslam_core.revisit_detector import KeyframeVectors, RevisitDetector
from semslam_core.semantic_descriptor import SemanticDescriptor, describe
from semslam_core.visual_vocabulary import VisualVocabulary
from service.assignment import DuplicateFrameError
from service.core_profile import ADOPTED_FROM, art_record, check_art_record, core_config, core_profile
from service.frame_preparation import FramePreparation, PreparedFrame
from service.map_follow import MapFollower
from service.mapper_index import CH_META, CH_ORB, CH_WORDS, KeyframeCodec, restore_index, revisit_config
from service.mapper_records import Candidate, FrameOutcome, Localization, LookupCandidate, RevisitMatch
from storage.records import NotFoundError, StoredStateError

log = logging.getLogger(__name__)



@dataclass
class _Plan:
    """One frame between its map decision (mapper lock), its database write (no lock) and its index update."""

    robot_id: str
    rob: _Robot
    seq: int
    stamp: float
    source: str | None
    desc: FrameDescription
    decision: object  # ResolverDecision
    vectors: KeyframeVectors
    revisit: RevisitMatch | None
    candidates: list[Candidate]
    new_place: bool
    place_id: int
    prev_place: int | None
    edge: tuple[int, int, str, float | None] | None
    kind: str
    keep: bool
    thumbnail: bytes | None
    patches: list  # (category, PatchRecord) whose best-fit patch changed
    local_words: np.ndarray  # the frame's words as vocabulary rows (map-wide ids once stored: vectors.words)
    art_state: dict
    new_words: tuple  # (vocabulary rows, descriptors) of the words to store with this frame
    ticket: int
    words: dict[str, float] | None = None  # the frame's place words (added to its place with the write)
    pose: tuple[float, float, float, float] | None = None  # stored with the frame when it is kept
    frame_id: int | None = None
    pruned: list[int] = field(default_factory=list)
    written: bool = False
    patch_source: list = field(default_factory=lambda: [None, None])  # [frame id, source] of this frame's patches


@dataclass
class _Robot:
    resolver: object  # semslam_core.location_resolver.LocationResolver
    place_id: int | None = None
    session_id: int | None = None
    frames: int = 0  # frames processed in this process
    on_route: bool = False  # last frame was a verified revisit
    last_seq: int | None = None


class Mapper:
    def __init__(self, store, settings, *, owner: str = "default"):
        self.store = store
        self.settings = settings
        self.owner = owner
        self._lock = threading.RLock()
        self._robot_locks: dict[str, threading.Lock] = {}
        self._ticket = 0  # map decisions taken (mapper lock) ...
        self._written = 0  # ... and written to the database, in that order
        self._pruned: set[int] = set()  # frames pruned by a write whose _apply has not run yet
        self._write_turn = threading.Condition()
        self.core = core_config(settings)
        self.rcfg = revisit_config(settings)
        self._frames = FramePreparation(self.core, self.rcfg.features, settings.revisit.thumbnail_width)
        self.sample_every = int(getattr(settings.storage, "frame_sample_every", 1) or 0)
        self.stats = {"frames": 0, "keyframes": 0, "places": 0, "revisits": 0, "errors": 0}
        self.profile = core_profile(settings)
        art_state = store.load_art_state(owner)
        try:
            art = FuzzyART.from_state(art_state) if art_state else None
        except (ValueError, KeyError, TypeError) as exc:
            raise StoredStateError(f"{store.url}: the stored ART state of owner {owner!r} is not a Fuzzy ART "
                                   f"network this software reads: {exc}") from None
        if art is not None and art.dim != self.core.signature.dim:
            raise ValueError(f"stored ART network has dim {art.dim}, the configured signature has "
                             f"{self.core.signature.dim}: the map was made with other core settings")
        if art_state:
            check_art_record(art_state, self.core.signature, self.profile)
        self._art_record = art_record(self.core, self.profile)  # saved with every ART state
        self.adopted_from = (art_state or {}).get(ADOPTED_FROM)  # service/map_owner.py
        if self.adopted_from:
            self._art_record[ADOPTED_FROM] = self.adopted_from
        self.memory = self._load_memory()
        self.pipeline = SemanticPipeline(self.core, art, self.memory)
        vocabulary = VisualVocabulary(self.rcfg.new_word_distance, self.rcfg.max_words)
        vocabulary.add_known(*store.words_after(-1))  # the map's vocabulary, shared by every daemon
        self.detector = RevisitDetector(self.rcfg, vocabulary, loader=self._load_keyframe,
                                        fis=self.core.make_fis())
        family = {owner} | ({self.adopted_from} if self.adopted_from else set())
        cells = self.rcfg.features.gradient_cells
        self.codec = KeyframeCodec(owner, family, self.rcfg.features.hog_dim,
                                   cells[0] * cells[1] * self.rcfg.features.gradient_bins)
        self._place_of: dict[int, int] = {}
        self._foreign: set[int] = set()  # keyframes of other owners' ART networks (their categories differ)
        self._gone: set[int] = set()  # keyframes found deleted when loaded for verification
        self._robots: dict[str, _Robot] = {}
        self._descriptors: dict[int, SemanticDescriptor] = {}  # reference frame descriptors, by place
        self._restored_rev = store.current_rev()  # read first: what restore_index reads is at least this
        self._last_restored = restore_index(store, self.codec, self.detector, self._place_of, self._foreign)
        self.follower: MapFollower | None = None

    # ------------------------------------------------------------------ restore
    def _load_memory(self) -> PatchMemory:
        mem = self.core.make_memory()
        for cat, e in self.store.load_patch_memory(self.owner).items():
            pixels = cv2.imdecode(np.frombuffer(e.pixels, np.uint8), cv2.IMREAD_UNCHANGED)
            if pixels is None or len(e.signature) != self.core.signature.dim:
                log.warning("patch memory of %s: category %d has %s; skipped", self.owner, cat,
                            "undecodable pixels" if pixels is None else
                            f"a {len(e.signature)}-d signature, not {self.core.signature.dim}-d")
                continue
            rec = PatchRecord(int(cat), np.asarray(e.signature, np.float64), pixels, float(e.distance),
                              (e.source_frame_id, e.source))
            self._hold(mem, rec, bytes(e.pixels) if bytes(e.pixels[:4]) == b"\x89PNG" else None, committed=True)
            mem.put(rec)
        return mem

    def _hold(self, mem: PatchMemory, rec: PatchRecord, png: bytes | None, committed: bool) -> None:
        """A record stored in the map (``committed``) is held without its pixels when there is one candidate per
        category (a record once replaced never comes back, so the map's patch of its category is its pixels:
        ``_stored_patch``), else as the PNG stored (lossless)."""
        if mem.candidates == 1 and committed:
            rec.drop_pixels(self._stored_patch)
        else:
            rec.keep_png(png)

    def _stored_patch(self, category: int) -> np.ndarray:
        e = self.store.load_patch(category, owner=self.owner)
        pixels = None if e is None else cv2.imdecode(np.frombuffer(e.pixels, np.uint8), cv2.IMREAD_UNCHANGED)
        if pixels is None:
            raise NotFoundError(f"patch memory of {self.owner}: no stored patch of category {category}")
        return pixels

    def follow(self, **opts) -> MapFollower:
        """Follow other daemons' writes to the map (service.map_follow): their keyframes become revisit candidates,
        their words part of the vocabulary. The daemon calls it; single-process use needs none."""
        if self.follower is None:
            self.follower = MapFollower(self, self._last_restored, seen_rev=self._restored_rev, **opts).start()
        return self.follower

    def map_info(self) -> dict:
        """This daemon's own counts, the map's (as last read by the follower) and the catch-up figures."""
        f = self.follower
        own = {"owner": self.owner, "keyframes": self.stats["keyframes"], "places": self.stats["places"],
               "revisits": self.stats["revisits"], "frames": self.stats["frames"],
               "vocabulary": len(self.detector.vocabulary), "indexed": len(self.detector)}
        return {"own": own, "map": dict(f.map_counts) if f else {}, "catch_up": f.stats() if f else None}

    def _load_keyframe(self, frame_id: int):
        """A verification candidate's (features, words, descriptor) from the database (the detector's cache missed
        it): only its keypoint and word vectors, unless the FIS similarity weighs in (then the whole frame)."""
        try:
            if self.rcfg.semantic_weight > 0:
                v = self.codec.stored(self.store.get_frame(frame_id, vectors=True, thumbnail=False))
                return v.features, v.words, v.descriptor
            vec = self.store.frame_channels(frame_id, (CH_META, CH_ORB, CH_WORDS))
            if CH_META not in vec:  # every keyframe has its meta row: the frame is gone
                raise NotFoundError(f"no frame {frame_id}")
            return self.codec.candidate(vec)
        except NotFoundError:  # pruned (e.g. by another daemon's retention): forgotten at the next _apply
            self._gone.add(int(frame_id))
            return None
        except Exception:  # unreadable: no geometric check for it
            return None

    def _robot(self, robot_id: str) -> _Robot:
        r = self._robots.get(robot_id)
        if r is not None:
            return r
        r = _Robot(self.core.make_resolver())
        state = self.store.robot_state(robot_id)
        if state is not None and state.last_place_id is not None:
            r.place_id = state.last_place_id
            r.resolver.reset(self._reference_descriptor(state.last_place_id))
        self._robots[robot_id] = r
        return r

    def _reference_descriptor(self, place_id: int) -> SemanticDescriptor | None:
        if place_id in self._descriptors:
            return self._descriptors[place_id]
        try:
            place = self.store.get_place(place_id)
            if place.reference_frame_id is None or place.reference_frame_id in self._foreign:
                return None  # another owner's categories: the caller re-anchors on its own frame
            rec = self.store.get_frame(place.reference_frame_id, vectors=False, thumbnail=False)
        except Exception:
            return None
        desc = SemanticDescriptor.from_dict(rec.descriptor) if rec.descriptor else None
        if desc is not None:
            self._descriptors[place_id] = desc
        return desc

    # ------------------------------------------------------------------ per frame
    def _prepare(self, image: np.ndarray, thumbnail: bool, words: bool = False, signatures: bool = True
                 ) -> PreparedFrame:
        """The frame's pure work (``FramePreparation.prepare``), outside the lock: two robots' frames (or a lookup)
        overlap on two cores."""
        return self._frames.prepare(image, self.detector.vocabulary, thumbnail, words, signatures)

    def _describe(self, sig: np.ndarray, learn: bool) -> FrameDescription:
        """``SemanticPipeline.describe_frame`` from precomputed patch signatures: Fuzzy ART (learning online unless
        ``learn=False``) -> clusters -> semantic descriptor (thesis 4.1). Needs the lock (the ART network)."""
        t0 = time.perf_counter()
        art = self.pipeline.art
        n_before = art.n_categories
        cats = art.learn(sig) if learn else art.categorize(sig)
        t1 = time.perf_counter()
        grid = cats.reshape(self.core.grid.rows, self.core.grid.cols)
        descriptor = describe(grid, min_size=self.core.min_cluster_size)
        t2 = time.perf_counter()
        return FrameDescription(grid, sig, descriptor, list(range(n_before, art.n_categories)),
                                {"art": (t1 - t0) * 1e3, "descriptor": (t2 - t1) * 1e3})

    def process_frame(self, robot_id: str, image: np.ndarray, seq: int, stamp: float,
                      source: str | None = None, pose: tuple[float, float, float, float] | None = None
                      ) -> FrameOutcome:
        """One frame of ``robot_id`` through description, resolver, revisit detection and storage (a robot in
        localization mode, ``daemon.mode`` / ``daemon.localize_robots``: ``localize`` instead). ``pose`` (x, y, z,
        yaw of the robot when the frame was taken) is stored with the frame when it is kept.

        Frames of one robot are processed one at a time (a per-robot lock: its resolver, filter and place);
        frames of different robots overlap: the mapper lock is held only for the steps on shared state
        (ART learning + index query; filter + map decision + memories; index add), not for the frame-only work
        before it, the geometric verification of the candidates, or the database write. Database writes keep
        the order of the decisions (a ticket), so the stored ART state never goes back in time."""
        if self.localizes(robot_id):
            return self.localize(robot_id, image, seq, stamp)

        clock = time.perf_counter
        t_in = clock()
        prep = self._prepare(image, thumbnail=True, words=True)
        patches = patch_view(to_bgr_uint8(prep.image), self.core.grid)
        t = clock()
        with self._robot_lock(robot_id):
            wait, t0 = clock() - t, clock()
            with self._lock:
                t1 = clock()
                desc = self._describe(prep.signatures, learn=True)
                t2 = clock()
                rob = self._robot(robot_id)
                decision = rob.resolver.update(desc.descriptor, desc.signatures)
                vectors = self.detector.vectors(prep.features, prep.gradient, desc.category_grid, desc.descriptor,
                                                learn=True, nearest=prep.nearest, hog=prep.hog)
                local_words = vectors.words  # vocabulary rows -> map-wide ids (words new here: -1 until stored)
                vectors.words = self.detector.vocabulary.global_ids(local_words)
                t3 = clock()
                ret = self.detector.begin_detect(robot_id, seq, vectors) if self.settings.revisit.enabled else None
            if ret is not None:
                self.detector.verify(vectors, ret)  # outside the lock: pure work on the candidates' keypoints
            t4 = clock()
            with self._lock:
                t5 = clock()
                det = self.detector.finish_detect(robot_id, seq, vectors, ret, k=5) if ret is not None else None
                plan = self._plan(robot_id, rob, seq, stamp, source, desc, decision, vectors, det, prep, patches,
                                  local_words)
                plan.pose = pose
                t6 = clock()
            self._write(plan)  # the database: outside the mapper lock, in decision order
            t7 = clock()
            with self._lock:
                t8 = clock()
                self._apply(plan)
                t9 = clock()
        wait += (t1 - t0) + (t5 - t4) + (t8 - t7)
        timings = dict(desc.timings_ms)
        # "total": this frame's wall time in the mapper, entry to return (lock waits included, shown as "wait")
        timings.update({"prepare": prep.ms, "wait": wait * 1e3, "describe": (t2 - t1) * 1e3,
                        "vectors": (t3 - t2) * 1e3, "revisit": ((t4 - t3) + (t6 - t5)) * 1e3,
                        "store": ((t7 - t6) + (t9 - t8)) * 1e3, "total": (clock() - t_in) * 1e3})
        timings["words"] = prep.words_ms  # part of "prepare"
        return FrameOutcome(robot_id, int(seq), float(stamp), int(plan.place_id), plan.new_place,
                            float(decision.similarity), plan.frame_id, plan.revisit, plan.candidates, timings,
                            plan.kind if plan.frame_id is not None else None)

    def resume_robot(self, robot_id: str) -> None:
        """Forget the robot's place, resolver and filter here: its next frame resumes from the map's robot state
        (another daemon mapped it meanwhile; ``service.assignment``). Its session goes on."""
        with self._robot_lock(robot_id), self._lock:
            old = self._robots.pop(robot_id, None)
            self.detector.reset_robot(robot_id)
            if old is not None:
                self._robot(robot_id).session_id = old.session_id

    def _robot_lock(self, robot_id: str) -> threading.Lock:
        with self._lock:
            lk = self._robot_locks.get(robot_id)
            if lk is None:
                lk = self._robot_locks[robot_id] = threading.Lock()
            return lk

    def _plan(self, robot_id, rob, seq, stamp, source, desc, decision, vectors, det, prep, patches,
              local_words) -> _Plan:
        """The map decision for one frame (mapper lock held): revisit / new place / same place, whether it is kept,
        the patch-memory update and snapshots of the shared state the database write needs."""
        candidates = [Candidate(c.key, self._place_of.get(c.key, -1), c.score)
                      for c in (det.candidates if det else [])]
        revisit = None
        if det is not None and det.revisit is not None and det.revisit.key in self._place_of:
            m = det.revisit
            revisit = RevisitMatch(self._place_of[m.key], m.key, m.score)
        rob.frames += 1
        new_place = False
        edge: tuple[int, int, str, float | None] | None = None
        prev_place = rob.place_id
        if revisit is not None:
            place_id = revisit.place_id
            if prev_place is not None and prev_place != place_id:
                edge = (prev_place, place_id, "traversal" if rob.on_route else "revisit", revisit.score)
            kind = "revisit"
        elif decision.new_place or prev_place is None:
            new_place, place_id, kind = True, -1, "place"  # the id comes with the write
        else:
            place_id, kind = prev_place, "sampled"
        keep = kind != "sampled" or (self.sample_every > 0 and rob.frames % self.sample_every == 0)
        # patch memory (shared): updated now; the pixels of the changed categories are written with the frame
        # a record's source is [frame id, source name]; the id is filled in when the frame is written (_write)
        patch_source = [None, source]
        changed = self.memory.update(desc.category_grid, desc.signatures, patches, patch_source,
                                     used=desc.used_categories)
        patches_out = [(cat, self.memory.best(cat)) for cat in changed]
        plan = _Plan(robot_id, rob, int(seq), float(stamp), source, desc, decision, vectors, revisit, candidates,
                     new_place, place_id, prev_place, edge, kind, keep, prep.thumbnail, patches_out, local_words,
                     {**self.pipeline.art.to_state(), **self._art_record}, self.detector.vocabulary.take_new(),
                     self._ticket + 1, prep.words, patch_source=patch_source)
        self._ticket += 1  # last: a ticket taken is always written (or given up) by _write
        return plan

    def _write(self, p: _Plan) -> None:
        """One frame's database transaction (no mapper lock; writes in ticket order)."""
        from storage import FrameRecord

        with self._write_turn:
            while self._written != p.ticket - 1:
                self._write_turn.wait()
        held: list = []  # (patch record, its PNG) written with this frame
        try:
            with self.store.write() as w:
                # at most once per frame across daemons (a hand-over): exact, after the map's write lock
                if w.frame_stored(p.robot_id, p.seq, p.stamp, other_than_session=p.rob.session_id):
                    raise DuplicateFrameError(f"robot {p.robot_id} frame {p.seq} is already in the map")
                if p.rob.session_id is None:
                    p.rob.session_id = w.begin_session(p.robot_id, p.stamp)
                self._store_words(w, p)
                if p.new_place:
                    p.place_id = w.add_place(p.robot_id, p.stamp)
                    if p.prev_place is not None:
                        p.edge = (p.prev_place, p.place_id, "traversal", None)
                else:
                    w.touch_place(p.place_id, p.stamp, robot_id=p.robot_id,
                                  visit=(p.revisit is not None and p.place_id != p.prev_place))
                if p.words is not None:
                    w.add_place_words(p.place_id, p.words)
                if p.keep:
                    d = p.desc
                    rec = FrameRecord(robot_id=p.robot_id, seq=p.seq, stamp=p.stamp, place_id=p.place_id,
                                      session_id=p.rob.session_id, kind=p.kind, category_grid=d.category_grid,
                                      descriptor=d.descriptor.to_dict(),
                                      vectors=self.codec.encode(p.robot_id, p.seq, p.vectors),
                                      thumbnail=p.thumbnail, similarity=float(p.decision.similarity),
                                      source=p.source, pose=p.pose)
                    p.frame_id = w.add_frame(rec)
                    if p.new_place:
                        w.set_reference_frame(p.place_id, p.frame_id)
                p.patch_source[0] = p.frame_id  # this frame's patch candidates now point at the stored frame
                if p.edge is not None:
                    w.add_edge(p.edge[0], p.edge[1], p.edge[2], score=p.edge[3], robot_id=p.robot_id, stamp=p.stamp)
                for cat, r in p.patches:  # a record may be a candidate from an earlier frame
                    src_frame, src_name = r.source
                    png = r.png()
                    if png is not None:
                        w.upsert_patch(cat, r.signature, png, distance=r.distance,
                                       source_frame_id=None if src_frame in self._pruned else src_frame,
                                       source=src_name, owner=self.owner)
                        held.append((r, png))
                w.save_art_state(p.art_state, owner=self.owner)
            for r, png in held:  # in memory as in the map (once committed: what _stored_patch reads)
                self._hold(self.memory, r, png, committed=w.committed)
            p.pruned = list(getattr(w, "pruned", []) or [])
            self._pruned.update(p.pruned)  # writes run in ticket order: the next write sees them
            p.written = True
        except BaseException:
            if len(p.new_words) > 2:
                self.detector.vocabulary.unassign(p.new_words[0])
            self.detector.vocabulary.release(p.new_words[0])  # not stored: the next frame stores them
            raise
        finally:
            with self._write_turn:
                self._written = p.ticket
                self._write_turn.notify_all()

    def _apply(self, p: _Plan) -> None:
        """After the write (mapper lock held): the index, the robot's place and the counters."""
        rob = p.rob
        gone, self._gone = self._gone, set()  # keyframes verification found deleted
        for fid in [*p.pruned, *gone]:
            self.detector.forget(fid)
            self._place_of.pop(fid, None)
        if p.pruned:  # patch candidates of pruned frames no longer have a frame to point at
            gone = set(p.pruned)
            self.memory.relabel_sources(lambda src: (None, src[1]) if src[0] in gone else src)
            self._pruned.difference_update(gone)
        if p.frame_id is not None:
            self.detector.add(p.robot_id, p.seq, p.frame_id, p.vectors)
            self._place_of[p.frame_id] = p.place_id
            self.stats["keyframes"] += 1
        if p.new_place:
            self.stats["places"] += 1
            if p.frame_id is not None:
                self._descriptors[p.place_id] = p.desc.descriptor
        if p.revisit is not None:
            self.stats["revisits"] += 1
            if p.place_id != p.prev_place:
                rob.resolver.reset(self._reference_descriptor(p.place_id) or p.desc.descriptor, p.desc.signatures)
        rob.on_route = p.revisit is not None
        rob.place_id = p.place_id
        rob.last_seq = p.seq
        self.stats["frames"] += 1

    def _store_words(self, w, p: _Plan) -> None:
        """The words this frame's decision (or an earlier one) created go into the map's vocabulary; the frame's
        words become map-wide ids (``p.vectors.words``: what is stored and indexed)."""
        rows, desc = p.new_words[:2]
        if len(rows):
            ids = w.add_words(desc, owner=self.owner)
            p.new_words = (rows, desc, ids)
            # now, before the commit: once committed, the follower must find them known (unassigned on failure)
            self.detector.vocabulary.assign(rows, ids)
        p.vectors.words = self.detector.vocabulary.global_ids(p.local_words)

    # ------------------------------------------------------------------ read-only
    def lookup(self, image: np.ndarray | None = None, frame_id: int | None = None, k: int = 5
               ) -> list[LookupCandidate]:
        """Ranked places for an image or a stored frame; never changes the map, the ART network, the vocabulary
        or any robot's filter. ``verified``: the candidate's evidence alone reaches the revisit threshold."""
        if (image is None) == (frame_id is None):
            raise ValueError("lookup needs exactly one of image or frame_id")
        if image is not None:
            prep = self._lookup_prepare(image)  # outside the lock
        else:
            rec = self.store.get_frame(int(frame_id), vectors=True, thumbnail=False)  # the store has its own locking
            vectors = self.codec.stored(rec)
            exclude = int(frame_id)
        with self._lock:
            if image is not None:
                vectors, exclude = self._lookup_vectors(prep), None
            # the geometric check only for the k candidates asked for (the fused retrieval order decides the rest)
            ret = self.detector.begin_rank(vectors, exclude_key=exclude, verify_top=max(int(k), 1))
        self.detector.verify(vectors, ret)  # outside the lock
        with self._lock:
            det = self.detector.finish_rank(ret, k=k)
            thr = self.rcfg.filter.threshold
            return [LookupCandidate(self._place_of.get(c.key, -1), c.key, c.score, c.score >= thr, c.margin)
                    for c in det.candidates]

    def localizes(self, robot_id: str) -> bool:
        d = getattr(self.settings, "daemon", None)
        return d is not None and (d.mode == "localize" or robot_id in d.localize_robots)

    def localize(self, robot_id: str, image: np.ndarray, seq: int, stamp: float, k: int = 5,
                 sequence: bool = True) -> Localization:
        """Match a robot's frame to the saved map without changing it (localization mode): no ART learning, no new
        visual words, no place, no write. ``sequence``: the robot's own temporal filter accumulates evidence over
        its recent frames (``RevisitDetector.localize``); False: each frame alone, as a lookup."""
        t0 = time.perf_counter()
        prep = self._lookup_prepare(image)  # outside the lock
        with self._lock:
            vectors = self._lookup_vectors(prep)
            det = (self.detector.localize(robot_id, int(seq), vectors, k=k) if sequence
                   else self.detector.rank(vectors, k=k))
            thr = self.rcfg.filter.threshold
            cands = [LookupCandidate(self._place_of.get(c.key, -1), c.key, c.score, c.score >= thr)
                     for c in det.candidates]
        best = cands[0] if cands else None
        verified = best is not None and best.verified
        revisit = RevisitMatch(best.place_id, best.frame_id, best.score) if verified else None
        return Localization(robot_id, int(seq), float(stamp), best.place_id if best else None,
                            best.frame_id if best else None, best.score if best else None, verified, cands,
                            {"prepare": prep.ms, "total": (time.perf_counter() - t0) * 1e3}, revisit)

    def _lookup_prepare(self, image: np.ndarray) -> PreparedFrame:  # signatures only if the ART layout / FIS weigh in
        r = self.rcfg
        return self._prepare(image, False, signatures=r.lookup_weights.layout > 0 or r.semantic_weight > 0)

    def _lookup_vectors(self, prep: PreparedFrame) -> KeyframeVectors:  # mapper lock held, nothing learned
        desc = self._describe(prep.signatures, learn=False) if prep.signatures is not None else None
        v = self.detector.vectors(prep.features, prep.gradient, desc and desc.category_grid,
                                  desc and desc.descriptor, learn=False, nearest=prep.nearest, hog=prep.hog)
        v.words = self.detector.vocabulary.global_ids(v.words)  # vocabulary rows -> map-wide word ids
        return v

    def close(self) -> None:
        if self.follower is not None:
            self.follower.stop()
        with self._lock:
            sessions = [(rid, r.session_id) for rid, r in self._robots.items() if r.session_id is not None]
            if sessions:
                with self.store.write() as w:
                    for _, sid in sessions:
                        w.end_session(sid)
                for rid, _ in sessions:
                    self._robots[rid].session_id = None
            flush = getattr(self.store, "flush", None)
            if flush is not None:
                flush()


__all__ = ["Candidate", "FrameOutcome", "Localization", "LookupCandidate", "Mapper", "RevisitMatch"]
