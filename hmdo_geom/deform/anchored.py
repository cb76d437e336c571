"""Contact targets anchored on the rigidly posed template, for the per-iteration re-detection (§4.3).

The solver re-detects the contacts at every iteration, as the paper does. Measuring them **on the
current mesh** (:meth:`~hmdo_geom.deform.contact.ContactDiffuser.targets` on the deformed vertices)
makes the targets move with the solution: a vertex that has left the hand is no longer a contact, the
diffusion of the contacts still inside pushes the others on from where they are now (an integral
action that winds up), and the normals tilt with the dent. On the synthetic squeeze (tiger, 300
nodes, contact + reg + rigid) this left the contact region 10 mm from the truth after 6 iterations
and 12.5 mm after 20, although the first targets of the penetrating vertices lay within 0.7 mm of it.

Here Eq. 9–11 are read on the posed template ``v̂`` as the paper writes them, and the re-detection only
**adds contact sources**:

* the sources are every vertex found inside the hand so far: on the rigidly posed template, and at
  each re-detection on the current mesh (a vertex the solve dragged into a finger joins them);
* each source's target is where the ray from its **posed** position ``v̂`` along the posed inward normal
  ``−n(v̂)`` leaves the hand (a source outside the hand at ``v̂`` first enters it along that ray); when
  that ray misses or runs past ``ContactOptions.max_depth``, the hand point closest to the vertex's
  position when it was found; the target then lies ``ContactOptions.target_margin`` farther on, just
  outside the hand. Its depth is ``d = |target − v̂|``. A source keeps its target;
* every other vertex's target is Eq. 10 on the posed template, ``v̂ − I(v̂) n(v̂)`` over all sources
  (``ContactOptions.reduction`` and ``diffusion_direction``; geodesics on the template).

The targets therefore change only when a source is added, and a solve that follows them converges
instead of drifting. :class:`AnchoredContacts` holds the sources of one frame; the solver builds one
per frame, ``AnchoredContacts(diffuser, posed_template, hand)``.
"""

from __future__ import annotations

import logging

import numpy as np

from hmdo_geom.deform.contact import ContactDiffuser, ContactTargets, DiffusionDirection, diffused_targets
from hmdo_geom.mesh.trimesh import TriMesh

logger = logging.getLogger(__name__)

__all__ = ["AnchoredContacts"]


class AnchoredContacts:
    """Contact sources and targets of one frame, anchored on the rigidly posed template.

    Parameters
    ----------
    diffuser : ContactDiffuser
        The template's diffuser (geodesics, hand queries, options).
    reference : (N, 3) float64, metres, world frame
        The rigidly posed template ``v̂`` (template order).
    hand : TriMesh, watertight, metres, world frame
    """

    def __init__(self, diffuser: ContactDiffuser, reference: np.ndarray, hand: TriMesh) -> None:
        ref = np.asarray(reference, dtype=np.float64)
        if ref.shape != (diffuser.n_vertices, 3):
            raise ValueError(f"reference: expected shape ({diffuser.n_vertices}, 3) (the template's), got {ref.shape}")
        self.diffuser = diffuser
        self.reference = ref
        self.hand = hand
        self.normals = diffuser.vertex_normals(ref)
        self._query = diffuser.hand_query(hand)
        self.sources = np.zeros(0, dtype=np.int64)  # sorted
        self.hits = np.zeros((0, 3))
        self._targets: ContactTargets | None = None

    @property
    def n_sources(self) -> int:
        return int(len(self.sources))

    def _exits(self, ids: np.ndarray, current: np.ndarray) -> np.ndarray:
        """(K, 3) targets of new sources ``ids``: the exit of the ray from v̂ along −n(v̂) (entering first when
        v̂ is outside the hand), else the hand point closest to the vertex in ``current`` (N, 3)."""
        hq = self._query
        p = self.reference[ids]
        d = -self.normals[ids]
        out = np.empty((len(ids), 3))
        start = p.copy()  # where each query starts inside the hand
        inside = hq.inside(p)
        if inside.any():
            out[inside] = hq.targets(p[inside], d[inside])
        outside = np.flatnonzero(~inside)
        if outside.size:
            hits = hq.cast(p[outside], d[outside])
            t_in = np.where(hits.hit, hits.t_hit, np.inf)
            ok = t_in < self.diffuser.options.max_depth
            start[outside] = current[ids[outside]]
            res = hq.closest(start[outside])
            if ok.any():
                start[outside[ok]] = p[outside[ok]] + (t_in[ok] + 1e-5)[:, None] * d[outside[ok]]
                res[ok] = hq.targets(start[outside[ok]], d[outside[ok]])
            out[outside] = res
        margin = self.diffuser.options.target_margin
        if margin > 0:  # just outside the hand: a solve that stops a hair short still leaves the hand
            u = out - start
            out += margin * u / np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
        return out

    def update(self, vertices: np.ndarray) -> ContactTargets:
        """Re-detect on ``vertices`` (N, 3) world frame (the current mesh): add new sources, return the targets.

        Returns
        -------
        ContactTargets
            ``penetrating``: vertices inside the hand **now** (what the solver escalates); ``hits`` and
            ``depth``: of every source (``sources``, sorted ids); ``targets``: anchored as the module
            describes; ``affected``: sources and the vertices they reach.
        """
        v = np.asarray(vertices, dtype=np.float64)
        if v.shape != self.reference.shape:
            raise ValueError(f"vertices: expected shape {self.reference.shape}, got {v.shape}")
        now = np.flatnonzero(self._query.inside(v)).astype(np.int64)
        if self._targets is None:  # the first call: the posed template's own penetration counts too
            now0 = np.flatnonzero(self._query.inside(self.reference)).astype(np.int64)
            new = np.union1d(now, now0)
        else:
            new = np.setdiff1d(now, self.sources)
        if new.size:
            hits = self._exits(new, v)
            src = np.concatenate([self.sources, new])
            order = np.argsort(src, kind="stable")
            self.sources, self.hits = src[order], np.concatenate([self.hits, hits])[order]
            self._targets = self._diffuse()
            logger.debug("anchored contacts: %d new sources, %d in all, %d inside now", new.size, self.n_sources,
                         now.size)
        elif self._targets is None:
            self._targets = self._diffuse()
        t = self._targets
        return ContactTargets(penetrating=now, hits=t.hits, depth=t.depth, targets=t.targets, affected=t.affected,
                              influence=t.influence, n_affecting=t.n_affecting)

    def _diffuse(self) -> ContactTargets:
        """Eq. 10–11 on the posed template over all sources."""
        dif = self.diffuser
        opts = dif.options
        n = dif.n_vertices
        src, hits, ref = self.sources, self.hits, self.reference
        if src.size == 0:
            return ContactTargets(penetrating=src, hits=hits, depth=np.zeros(0), targets=ref.copy(), affected=src,
                                  influence=np.zeros(n), n_affecting=np.zeros(n, dtype=np.int64))
        depth = np.linalg.norm(hits - ref[src], axis=1)
        u = (hits - ref[src]) / np.maximum(depth, 1e-300)[:, None]
        influence, strongest, count, push = dif.spread(
            src, depth, u if opts.diffusion_direction == DiffusionDirection.PENETRATION else None)
        targets, moved = diffused_targets(ref, self.normals, influence=influence, strongest=strongest, count=count,
                                          push=push, options=opts)
        targets[src] = hits
        moved[src] = True
        return ContactTargets(penetrating=src, hits=hits, depth=depth, targets=targets,
                              affected=np.flatnonzero(moved).astype(np.int64), influence=influence, n_affecting=count)
